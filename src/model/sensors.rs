//! Sensors: load cell (force), DVRT (piston position) and the HPU pressure transducer, with
//! Gaussian noise and quantisation, from a seeded generator so every run is reproducible.
//!
//! The generator is xoshiro256** seeded through splitmix64; normal deviates by Box-Muller.
//! No allocation, no clock, no global state: the same seed gives the same samples anywhere.

use serde::{Deserialize, Serialize};

use crate::validate::{non_negative, InvalidParam};

/// A small, seedable, allocation-free PRNG (xoshiro256**).
#[derive(Debug, Clone)]
pub struct Rng {
    s: [u64; 4],
    spare: Option<f64>,
}

impl Rng {
    /// Seed through splitmix64, as the xoshiro authors recommend.
    pub fn new(seed: u64) -> Self {
        let mut z = seed;
        let mut next = || {
            z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut x = z;
            x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            x ^ (x >> 31)
        };
        Self {
            s: [next(), next(), next(), next()],
            spare: None,
        }
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let out = s[1].wrapping_mul(5).rotate_left(7).wrapping_mul(9);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        out
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Standard normal deviate.
    pub fn normal(&mut self) -> f64 {
        if let Some(z) = self.spare.take() {
            return z;
        }
        let u1 = 1.0 - self.uniform(); // (0, 1]
        let u2 = self.uniform();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
        self.spare = Some(r * s);
        r * c
    }
}

/// Noise and resolution of one sensor channel (SI units of that channel).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Channel {
    /// Standard deviation of additive white noise.
    pub noise_std: f64,
    /// Quantisation step (0 = none).
    pub lsb: f64,
}

impl Channel {
    /// A perfect channel.
    pub const IDEAL: Channel = Channel {
        noise_std: 0.0,
        lsb: 0.0,
    };

    /// Check every field.
    pub fn validate(&self, name: &str, max: f64) -> Result<(), InvalidParam> {
        non_negative(&format!("{name}.noise_std"), self.noise_std, max)?;
        non_negative(&format!("{name}.lsb"), self.lsb, max)
    }

    /// One measurement of `truth`. Draws from `rng` only when there is noise.
    #[inline]
    pub fn sample(&self, truth: f64, rng: &mut Rng) -> f64 {
        let v = if self.noise_std > 0.0 {
            truth + self.noise_std * rng.normal()
        } else {
            truth
        };
        if self.lsb > 0.0 {
            (v / self.lsb).round() * self.lsb
        } else {
            v
        }
    }
}

/// All sensors of the plant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct SensorParams {
    /// Load cell, N.
    pub force: Channel,
    /// DVRT, m.
    pub position: Channel,
    /// HPU supply pressure transducer, Pa.
    pub supply: Channel,
}

impl SensorParams {
    /// Perfect sensors (Appendix B).
    pub const IDEAL: SensorParams = SensorParams {
        force: Channel::IDEAL,
        position: Channel::IDEAL,
        supply: Channel::IDEAL,
    };

    /// Check every field.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        self.force.validate("force", 1.0e4)?;
        self.position.validate("position", 0.1)?;
        self.supply.validate("supply", 1.0e7)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_samples() {
        let (mut a, mut b) = (Rng::new(7), Rng::new(7));
        for _ in 0..100 {
            assert_eq!(a.next_u64(), b.next_u64());
        }
        assert_ne!(Rng::new(7).next_u64(), Rng::new(8).next_u64());
    }

    #[test]
    fn normal_has_unit_variance() {
        let mut r = Rng::new(1);
        let n = 200_000;
        let (mut m, mut v) = (0.0, 0.0);
        for _ in 0..n {
            let z = r.normal();
            m += z;
            v += z * z;
        }
        m /= n as f64;
        v = v / n as f64 - m * m;
        assert!(m.abs() < 0.01 && (v - 1.0).abs() < 0.02, "{m} {v}");
    }

    #[test]
    fn quantises_to_lsb() {
        let c = Channel {
            noise_std: 0.0,
            lsb: 0.5,
        };
        let mut r = Rng::new(0);
        assert_eq!(c.sample(1.26, &mut r), 1.5);
        assert_eq!(c.sample(-1.24, &mut r), -1.0);
        assert_eq!(Channel::IDEAL.sample(1.234, &mut r), 1.234);
    }
}
