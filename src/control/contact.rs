//! Contact detection: each link's external force, estimated every cycle from the load cells
//! and the DVRTs through the chain's dynamics, and a contact declared when it passes that
//! link's threshold for a number of cycles.
//!
//! The estimate is the whole-chain observer ([`super::chain_observer`], thesis 2.4 and Table
//! 2.3) with its four load states taken as forces along the rods
//! ([`ChainObserverParams::external`]): what the chain model `M(theta) theta'' + c = D (F -
//! B v) + D F_ext` does not hold, in the units of each link's load cell. It uses the
//! mechanics alone (masses, levers, drag) and the measured rod forces, never the hydraulics,
//! so a wrong bulk modulus or valve gain does not move it. A force on a link reaches every
//! joint before it through the chain (a hand on the fin pushes links 1-3 too), and the
//! observer's first estimate of a force on one link spills onto its neighbours, so the contact
//! is placed on the link whose estimate stands furthest beyond its threshold, as a share of
//! that threshold.
//!
//! How fast it can see a force is set by the sensors: a force `F` on an effective mass `m`
//! moves the rod `F t^2 / 2m` in `t`, which the DVRT's noise must resolve. The random walk
//! `qd` trades that speed against the estimate's noise.
//!
//! Fixed-size state; [`ContactParams::step`] allocates nothing.

use super::chain_observer::{ChainObserverParams, ChainObserverState};
use super::design::link_model;
use super::observer::MAX_COAST;
use crate::model::{PlantParams, N_LINKS};

/// The observer's random walk on each external force, N^2/s: the fastest estimate whose
/// noise still lets link 4 see 50 N within 4 cycles (docs/contact.md).
pub const CONTACT_QD: f64 = 1.0e4;
/// Cycles of healthy readings before a contact can be declared: the observer's start from
/// rest on the first readings has settled.
pub const ARM_CYCLES: u32 = 400;
/// A rod this close to its end stop is at it, m.
pub const STOP_MARGIN_M: f64 = 0.3e-3;
/// Cycles after a rod was last at its end stop, or periods were skipped, before a contact can
/// be declared: a stop's impact is a force the load cell reads, too fast for one sample a
/// period to follow, and skipped periods leave the observer predicting without readings.
pub const HOLDOFF_CYCLES: u32 = 40;

/// The detector's validated settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactParams {
    observer: ChainObserverParams,
    /// Per link: the external force beyond which it is in contact, N.
    pub threshold_n: [f64; N_LINKS],
    /// Consecutive cycles beyond it that declare the contact.
    pub cycles: u32,
    /// Each rod's end stops, m from centre (`None`: no stops).
    stroke_m: [Option<f64>; N_LINKS],
}

/// Its state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ContactState {
    obs: ChainObserverState,
    /// Per link, consecutive cycles beyond the threshold.
    over: [u32; N_LINKS],
    /// Consecutive cycles with every reading.
    healthy: u32,
    /// Cycles since a rod was last at an end stop or periods were skipped.
    quiet: u32,
}

/// One cycle's estimate and finding.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ContactOut {
    /// Each link's external force at its rod, N (0 while the readings are missing).
    pub force_n: [f64; N_LINKS],
    /// Links beyond their threshold this cycle.
    pub beyond: [bool; N_LINKS],
    /// Whether a contact could be declared this cycle (the readings whole long enough, every
    /// rod clear of its end stops).
    pub armed: bool,
    /// The contact found this cycle, 0-based link: the last link beyond its threshold for
    /// the configured cycles and the furthest beyond it (as a share of it).
    pub found: Option<usize>,
}

impl ContactParams {
    /// On the plant description's chain (`None` on an independent load or a chain the
    /// observer cannot invert), period `t`; thresholds and cycles as configured (validated
    /// by the configuration).
    pub fn new(
        plant: &PlantParams,
        threshold_n: [f64; N_LINKS],
        cycles: u32,
        t: f64,
    ) -> Option<Self> {
        let models = std::array::from_fn(|n| link_model(plant, n));
        let observer = ChainObserverParams::external(plant, &models, CONTACT_QD, t)?;
        Some(Self {
            observer,
            threshold_n,
            cycles: cycles.max(1),
            stroke_m: plant.links.map(|l| l.stroke_m),
        })
    }

    /// One cycle: the four readings (`None` for a link whose frame failed), `gap` periods
    /// skipped since the last. A missing reading disarms the detector until the readings have
    /// been whole for [`ARM_CYCLES`] again; a rod at its end stop, or a skipped period, holds it
    /// off for [`HOLDOFF_CYCLES`].
    #[inline]
    pub fn step(
        &self,
        st: &mut ContactState,
        reading: &[Option<(f64, f64)>; N_LINKS],
        gap: u32,
    ) -> ContactOut {
        if reading.iter().any(Option::is_none) || gap > MAX_COAST {
            *st = ContactState::default();
            return ContactOut::default();
        }
        let force = reading.map(|r| r.map_or(0.0, |r| r.0));
        let pos = reading.map(|r| r.map_or(0.0, |r| r.1));
        let est = self.observer.step(&mut st.obs, &force, &pos, gap);
        if !est.iter().all(|e| e.d.is_finite()) {
            // the observer lost itself: start it again on the next readings, disarmed
            *st = ContactState::default();
            return ContactOut::default();
        }
        st.healthy = st.healthy.saturating_add(1);
        let at_stop = (0..N_LINKS)
            .any(|n| self.stroke_m[n].is_some_and(|s| pos[n].abs() >= s - STOP_MARGIN_M));
        st.quiet = if at_stop || gap > 0 {
            0
        } else {
            st.quiet.saturating_add(1)
        };
        let armed = st.healthy > ARM_CYCLES && st.quiet > HOLDOFF_CYCLES;
        let mut out = ContactOut {
            force_n: est.map(|e| e.d),
            armed,
            ..ContactOut::default()
        };
        for n in 0..N_LINKS {
            let beyond = armed && out.force_n[n].abs() > self.threshold_n[n];
            out.beyond[n] = beyond;
            st.over[n] = if beyond {
                st.over[n].saturating_add(1)
            } else {
                0
            };
        }
        let ratio = |n: usize| out.force_n[n].abs() / self.threshold_n[n];
        out.found = (0..N_LINKS)
            .filter(|&n| st.over[n] >= self.cycles)
            .max_by(|&a, &b| ratio(a).total_cmp(&ratio(b)));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::contact::{Contact, Contacts};
    use crate::model::presets;
    use crate::model::sensors::Rng;

    /// The first cycle a rod force of `force_n` on `link` (1-4) starting at 3 s is found on
    /// the vcuuv chain, moved by four valve sines, counted from its start; `None` if not
    /// within 1 s.
    fn delay(link: usize, force_n: f64, threshold: f64) -> (Option<u32>, Option<usize>) {
        let t = 0.0025;
        let mut p = presets::vcuuv();
        let det = ContactParams::new(&p, [threshold; N_LINKS], 1, t).unwrap();
        p.contacts = Contacts(vec![Contact::Pulse {
            link,
            force_n,
            start_s: 3.0,
            duration_s: 1.0,
        }]);
        let mut st = ContactState::default();
        let mut ps = p.initial_state();
        let mut rng = Rng::new(3);
        for k in 0..1600u32 {
            let tk = f64::from(k) * t;
            let u = std::array::from_fn(|n| {
                0.04 * (std::f64::consts::TAU * (0.7 + 0.4 * n as f64) * tk).sin()
            });
            let m = p.measure(&ps, &mut rng);
            let r = std::array::from_fn(|n| Some((m.force_n[n], m.position_m[n])));
            let out = det.step(&mut st, &r, 0);
            if let Some(found) = out.found {
                let onset = (3.0 / t) as u32;
                return (k.checked_sub(onset), Some(found));
            }
            p.step(&mut ps, &u, t);
        }
        (None, None)
    }

    #[test]
    fn a_force_at_the_rod_of_the_fin_is_found_within_four_cycles_on_its_link() {
        let (cycles, link) = delay(4, 80.0, 40.0);
        assert_eq!(link, Some(3));
        assert!(cycles.is_some_and(|c| c <= 4), "{cycles:?}");
        let (cycles, link) = delay(4, -80.0, 40.0);
        assert_eq!(link, Some(3));
        assert!(cycles.is_some_and(|c| c <= 4), "{cycles:?}");
    }

    #[test]
    fn a_force_on_link_two_is_placed_on_link_two() {
        let (cycles, link) = delay(2, 300.0, 40.0);
        assert_eq!(link, Some(1), "found after {cycles:?}");
    }

    #[test]
    fn nothing_is_found_without_a_contact_and_a_missing_reading_disarms() {
        assert_eq!(delay(4, 0.0, 40.0), (None, None));
        let p = presets::vcuuv();
        let det = ContactParams::new(&p, [1.0; N_LINKS], 1, 0.0025).unwrap();
        let mut st = ContactState::default();
        let whole = [Some((500.0, 0.0)); N_LINKS];
        for _ in 0..ARM_CYCLES {
            assert_eq!(det.step(&mut st, &whole, 0).found, None);
        }
        // armed now: a rod held against 500 N at rest is in contact
        assert_eq!(det.step(&mut st.clone(), &whole, 0).found, Some(3));
        let mut torn = whole;
        torn[2] = None;
        let out = det.step(&mut st, &torn, 0);
        assert_eq!(out, ContactOut::default());
        assert_eq!(st, ContactState::default());
    }

    #[test]
    fn an_independent_load_has_no_detector() {
        let p = presets::thesis_matlab();
        assert!(ContactParams::new(&p, [50.0; N_LINKS], 2, 0.0025).is_none());
    }
}
