//! Unit conversions and the thesis's imperial figures in SI.
//!
//! Everything inside finforce is SI (m, kg, s, N, Pa, rad). The thesis prints psi, lbm, inches
//! and degrees; those are converted here, once, with the exact factors. Appendix B's own
//! `Kt * 1.2E-2` shortcut for m^3/s/sqrt(psi) -> m^3/s/sqrt(Pa) is kept only in the
//! `thesis-matlab` preset, which reproduces that script exactly.

/// Pascal per psi (exact by definition of the pound-force and the inch).
pub const PA_PER_PSI: f64 = 6_894.757_293_168_361;
/// Kilogram per pound-mass.
pub const KG_PER_LBM: f64 = 0.453_592_37;
/// Metre per inch.
pub const M_PER_IN: f64 = 0.0254;
/// kg m^2 per lbm in^2.
pub const KGM2_PER_LBMIN2: f64 = KG_PER_LBM * M_PER_IN * M_PER_IN;

/// psi to Pa.
pub fn psi(p: f64) -> f64 {
    p * PA_PER_PSI
}

/// Degrees to radians.
pub fn deg(d: f64) -> f64 {
    d.to_radians()
}

/// Flow constant from the data-sheet unit m^3/s/sqrt(psi) (Table 2.1) to m^3/s/sqrt(Pa).
pub fn kt_from_sqrt_psi(kt: f64) -> f64 {
    kt / PA_PER_PSI.sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn appendix_b_shortcut_is_close_to_exact() {
        // Appendix B: "Kt = Kt * 1.2E-2 % m^3/s*sqrt(Pa) (necessary conversion to SI)"
        let exact = kt_from_sqrt_psi(8.0e-7);
        assert!((exact / 9.6e-9 - 1.0).abs() < 0.01, "{exact}");
    }

    #[test]
    fn twelve_hundred_psi() {
        // Appendix B: "Ps = 8.27E6; % Supply pressure = 1200psi"
        assert!((psi(1200.0) - 8.27e6).abs() < 0.01e6);
    }
}
