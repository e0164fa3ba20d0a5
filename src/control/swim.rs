//! The travelling-wave swimming reference, `theta_n(t) = A_n sin(2 pi f t - phi_n)` (Barrett's
//! travelling sinusoid, thesis 1.2), converted to piston position by `x = theta / Ka`.
//! Pure, no allocation.

use serde::{Deserialize, Serialize};

use super::super::model::N_LINKS;
use crate::validate::{in_range, non_negative, InvalidParam};

/// Swim settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SwimParams {
    /// Tail-beat frequency, Hz.
    pub freq_hz: f64,
    /// Joint amplitude per link, degrees.
    #[serde(deserialize_with = "crate::validate::exact_array")]
    pub amp_deg: [f64; N_LINKS],
    /// Phase lag per link, degrees.
    #[serde(deserialize_with = "crate::validate::exact_array")]
    pub phase_deg: [f64; N_LINKS],
}

impl SwimParams {
    /// Check every field.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        non_negative("freq_hz", self.freq_hz, 5.0)?;
        for n in 0..N_LINKS {
            in_range(&format!("amp_deg[{n}]"), self.amp_deg[n], 0.0, 45.0)?;
            in_range(&format!("phase_deg[{n}]"), self.phase_deg[n], -360.0, 360.0)?;
        }
        Ok(())
    }

    /// Joint angle and rate of link `n` at time `t`, rad and rad/s.
    pub fn angle(&self, n: usize, t: f64) -> (f64, f64) {
        let w = std::f64::consts::TAU * self.freq_hz;
        let arg = w * t - self.phase_deg[n].to_radians();
        let a = self.amp_deg[n].to_radians();
        (a * arg.sin(), a * w * arg.cos())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn travelling_wave_lags_down_the_tail() {
        let s = SwimParams {
            freq_hz: 1.0,
            amp_deg: [5.0, 8.0, 12.0, 30.0],
            phase_deg: [0.0, 30.0, 60.0, 90.0],
        };
        s.validate().unwrap();
        // link 4 peaks a quarter period after link 1
        assert!((s.angle(0, 0.25).0 - 5f64.to_radians()).abs() < 1e-12);
        assert!((s.angle(3, 0.5).0 - 30f64.to_radians()).abs() < 1e-12);
    }
}
