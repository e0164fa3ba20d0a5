//! Small fixed-size matrix helpers of the controllers' design (exact zero-order-hold
//! discretisation): computed when parameters are built, never on the control path.

use nalgebra::SMatrix;

/// `exp(M)` of a small square matrix: scaling and squaring of a Taylor series (build time only).
pub fn expm<const N: usize>(m: SMatrix<f64, N, N>) -> SMatrix<f64, N, N> {
    let norm = m.abs().row_sum().max();
    let mut squarings = 0;
    let mut scale = 1.0;
    while norm * scale > 0.25 && squarings < 60 {
        scale *= 0.5;
        squarings += 1;
    }
    let a = m * scale;
    let mut term = SMatrix::<f64, N, N>::identity();
    let mut sum = term;
    for k in 1..=18 {
        term = term * a / k as f64;
        sum += term;
    }
    for _ in 0..squarings {
        sum = sum * sum;
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn expm_matches_a_rotation() {
        let w = 3.0;
        let m = nalgebra::Matrix2::new(0.0, w, -w, 0.0);
        let e = expm(m);
        assert!((e[(0, 0)] - w.cos()).abs() < 1e-12);
        assert!((e[(0, 1)] - w.sin()).abs() < 1e-12);
    }
}
