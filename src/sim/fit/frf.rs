//! Frequency responses of an experiment (Welch's method: Hann windows, half overlap, `H =
//! S_uy / S_uu`, coherence `|S_uy|^2 / (S_uu S_yy)`), and the lightly damped modes in them:
//! a peak of the magnitude at least [`PEAK_DB`] above both sides within a factor 1.6 in
//! frequency, where the coherence is at least [`MIN_COHERENCE`], with its damping from the
//! half-power width. The fitted model's own response is set beside the measured one
//! ([`model_force_response`]), so a mode the model does not have (a linkage or load-cell
//! mode) stands out. Offline only; allocates.

use nalgebra::Complex;

use super::Fit;

type C = Complex<f64>;

/// A peak must stand this far above its surroundings, dB.
pub const PEAK_DB: f64 = 6.0;
/// Coherence a peak needs to count.
pub const MIN_COHERENCE: f64 = 0.8;
/// A mode the model lacks below this frequency makes `arc`'s default poles unsafe (the design
/// note: 60/150 Hz poles unstable with a linkage mode at or below about 50 Hz, fine from 65).
pub const SAFE_MODE_HZ: f64 = 65.0;

/// One frequency of a response.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct FrfPoint {
    /// Frequency, Hz.
    pub hz: f64,
    /// Magnitude (output unit per valve unit).
    pub mag: f64,
    /// Phase, degrees.
    pub phase_deg: f64,
    /// Coherence, 0..1.
    pub coherence: f64,
}

/// A lightly damped mode.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Mode {
    /// Frequency, Hz.
    pub hz: f64,
    /// Damping ratio from the half-power width.
    pub damping: f64,
    /// Height above its surroundings, dB.
    pub prominence_db: f64,
    /// The fitted model has it too (its own response peaks within 15 % of it).
    pub in_model: bool,
}

fn fft(x: &mut [C]) {
    let n = x.len();
    let mut j = 0;
    for i in 1..n {
        let mut bit = n >> 1;
        while j & bit != 0 {
            j ^= bit;
            bit >>= 1;
        }
        j |= bit;
        if i < j {
            x.swap(i, j);
        }
    }
    let mut len = 2;
    while len <= n {
        let w = C::from_polar(1.0, -std::f64::consts::TAU / len as f64);
        for s in (0..n).step_by(len) {
            let mut wk = C::new(1.0, 0.0);
            for k in 0..len / 2 {
                let a = x[s + k];
                let b = x[s + k + len / 2] * wk;
                x[s + k] = a + b;
                x[s + k + len / 2] = a - b;
                wk *= w;
            }
        }
        len <<= 1;
    }
}

/// The response from `u` to `y` sampled every `dt`, in windows of `nseg` samples (a power of
/// two), at the bins between `lo_hz` and `hi_hz`.
pub fn welch(u: &[f64], y: &[f64], dt: f64, nseg: usize, lo_hz: f64, hi_hz: f64) -> Vec<FrfPoint> {
    let n = u.len().min(y.len());
    let nseg = nseg
        .next_power_of_two()
        .min(n.next_power_of_two() / 2)
        .max(16);
    if n < nseg {
        return vec![];
    }
    let win: Vec<f64> = (0..nseg)
        .map(|i| 0.5 - 0.5 * (std::f64::consts::TAU * i as f64 / nseg as f64).cos())
        .collect();
    let bins = nseg / 2;
    let (mut suu, mut syy) = (vec![0.0; bins], vec![0.0; bins]);
    let mut suy = vec![C::new(0.0, 0.0); bins];
    let mut start = 0;
    while start + nseg <= n {
        let seg = |v: &[f64]| -> Vec<C> {
            let m = v[start..start + nseg].iter().sum::<f64>() / nseg as f64;
            let mut c: Vec<C> = (0..nseg)
                .map(|i| C::new((v[start + i] - m) * win[i], 0.0))
                .collect();
            fft(&mut c);
            c
        };
        let (fu, fy) = (seg(u), seg(y));
        for k in 0..bins {
            suu[k] += fu[k].norm_sqr();
            syy[k] += fy[k].norm_sqr();
            suy[k] += fu[k].conj() * fy[k];
        }
        start += nseg / 2;
    }
    let df = 1.0 / (nseg as f64 * dt);
    (1..bins)
        .filter(|&k| (lo_hz..=hi_hz).contains(&(k as f64 * df)))
        .filter(|&k| suu[k] > 0.0 && syy[k] > 0.0)
        .map(|k| {
            let h = suy[k] / suu[k];
            FrfPoint {
                hz: k as f64 * df,
                mag: h.norm(),
                phase_deg: h.arg().to_degrees(),
                coherence: (suy[k].norm_sqr() / (suu[k] * syy[k])).min(1.0),
            }
        })
        .collect()
}

/// The fitted model's response from the valve command to the force at `hz`, linearised at
/// the experiment's mean supply and small load pressure, with the measured response to the
/// position `hx` closing the load (the model does not describe the load).
pub fn model_force_response(fit: &Fit, hz: f64, hx: C, dt: f64) -> C {
    let w = std::f64::consts::TAU * hz;
    let s = C::new(0.0, w);
    let wn = std::f64::consts::TAU * fit.spool_hz.value;
    let z = fit.spool_damping.value;
    let spool = wn * wn / (s * s + 2.0 * z * wn * s + wn * wn);
    // the sample mean and the transport delay
    let delay = (-s * dt * (fit.delay_samples + 0.5)).exp();
    let gain = fit.th1.value * fit.ps_mean_pa.sqrt() / (1.0 - fit.dead_zone.value);
    let leak = fit.th3.map_or(0.0, |t| t.value);
    (spool * delay * gain - s * fit.th2.value * hx) / (s + leak)
}

/// Bins `i - 2 ..= i + 2` are all coherent.
fn coherent_around(points: &[FrfPoint], i: usize) -> bool {
    points[i - 2..=i + 2]
        .iter()
        .all(|q| q.coherence >= MIN_COHERENCE)
}

/// The highest frequency with five coherent bins in a row around it (0: none), Hz.
pub fn coherent_to_hz(points: &[FrfPoint]) -> f64 {
    (2..points.len().saturating_sub(2))
        .filter(|&i| coherent_around(points, i))
        .map(|i| points[i].hz)
        .fold(0.0, f64::max)
}

/// The lightly damped modes of a response, lowest first.
pub fn modes(points: &[FrfPoint]) -> Vec<Mode> {
    let db = |m: f64| 20.0 * m.max(1e-300).log10();
    let mut out = vec![];
    for (i, p) in points.iter().enumerate() {
        if i < 2 || i + 2 >= points.len() || !coherent_around(points, i) {
            continue;
        }
        let local_max = points[i - 1].mag < p.mag && points[i + 1].mag <= p.mag;
        if !local_max {
            continue;
        }
        let side = |lo: f64, hi: f64| {
            let v: Vec<f64> = points
                .iter()
                .filter(|q| q.hz >= lo && q.hz <= hi)
                .map(|q| db(q.mag))
                .collect();
            v.iter().copied().fold(f64::INFINITY, f64::min)
        };
        let left = side(p.hz / 1.6, p.hz * 0.97);
        let right = side(p.hz * 1.03, p.hz * 1.6);
        if !(left.is_finite() && right.is_finite()) {
            continue;
        }
        let prominence = db(p.mag) - left.max(right);
        if prominence < PEAK_DB {
            continue;
        }
        // half-power points
        let half = p.mag / std::f64::consts::SQRT_2;
        let f1 = points[..i]
            .iter()
            .rev()
            .find(|q| q.mag < half)
            .map(|q| q.hz);
        let f2 = points[i..].iter().find(|q| q.mag < half).map(|q| q.hz);
        let damping = match (f1, f2) {
            (Some(a), Some(b)) => (b - a) / (2.0 * p.hz),
            _ => f64::NAN,
        };
        out.push(Mode {
            hz: p.hz,
            damping,
            prominence_db: prominence,
            in_model: false,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_known_system_is_measured_with_full_coherence() {
        // y = 2 u delayed by one sample: |H| = 2, phase = -w dt
        let dt = 0.0025;
        let mut r = crate::model::sensors::Rng::new(3);
        let u: Vec<f64> = (0..8192).map(|_| r.normal()).collect();
        let y: Vec<f64> = (0..8192usize)
            .map(|k| 2.0 * u[k.saturating_sub(1)])
            .collect();
        let h = welch(&u, &y, dt, 512, 1.0, 100.0);
        assert!(!h.is_empty());
        for p in &h {
            assert!((p.mag - 2.0).abs() < 0.02, "{p:?}");
            let want = -(360.0 * p.hz * dt);
            assert!((p.phase_deg - want).abs() < 1.0, "{p:?}");
            assert!(p.coherence > 0.99);
        }
    }

    #[test]
    fn a_lightly_damped_mode_is_found_with_its_damping() {
        // a 45 Hz mode with damping 0.05 on a flat response
        let (f0, z) = (45.0, 0.05);
        let points: Vec<FrfPoint> = (1..400)
            .map(|i| {
                let hz = i as f64 * 0.25;
                let r = hz / f0;
                let mag = 1.0 / ((1.0 - r * r).powi(2) + (2.0 * z * r).powi(2)).sqrt();
                FrfPoint {
                    hz,
                    mag,
                    phase_deg: 0.0,
                    coherence: 0.95,
                }
            })
            .collect();
        let m = modes(&points);
        assert_eq!(m.len(), 1, "{m:?}");
        assert!((m[0].hz - 45.0).abs() < 0.5);
        assert!((m[0].damping - 0.05).abs() < 0.01, "{:?}", m[0]);
    }
}
