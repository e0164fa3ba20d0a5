//! Hydraulic power unit: a differential pressure source regulated bang-bang (thesis 2.1).
//!
//! "This source varies around the ideal pressure by around +-50 psi, and is controlled by
//! simple on-off control. A pressure drop of 100 psi takes several seconds to occur, while a
//! pumping action of under a second may cause a brief transient." Modelled as an accumulator
//! pressure that decays slowly (leakage plus the flow the valves draw), a pump that switches on
//! at `setpoint - band` and off at `setpoint + band`, and a decaying pressure spike at each pump
//! start. `Constant` is Appendix B's ideal source. Pure, no allocation.

use serde::{Deserialize, Serialize};

use crate::validate::{non_negative, positive, InvalidParam};

/// HPU model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum HpuParams {
    /// An ideal, constant supply pressure.
    Constant {
        /// Supply pressure, Pa.
        ps_pa: f64,
    },
    /// Bang-bang regulated accumulator.
    BangBang {
        /// Set point, Pa.
        setpoint_pa: f64,
        /// Half-width of the hysteresis band, Pa (50 psi on the vehicle).
        band_pa: f64,
        /// Pressure rise rate while the pump runs, Pa/s.
        pump_rate_pa_s: f64,
        /// Pressure decay rate with the pump off and no flow drawn, Pa/s.
        decay_pa_s: f64,
        /// Pressure drop per unit volume drawn by the valves, Pa/m^3.
        drop_pa_per_m3: f64,
        /// Amplitude of the spike at pump start, Pa.
        transient_pa: f64,
        /// Decay time constant of that spike, s.
        transient_tau_s: f64,
    },
}

/// HPU state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HpuState {
    /// Accumulator pressure, Pa.
    pub p_pa: f64,
    /// Pump running.
    pub pump_on: bool,
    /// Current pump-start transient, Pa.
    pub transient_pa: f64,
    /// The pump has failed and never starts (the emulator's `hpu-loss` fault).
    pub pump_failed: bool,
}

impl HpuParams {
    /// Check every field.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        match *self {
            HpuParams::Constant { ps_pa } => positive("ps_pa", ps_pa, 35.0e6),
            HpuParams::BangBang {
                setpoint_pa,
                band_pa,
                pump_rate_pa_s,
                decay_pa_s,
                drop_pa_per_m3,
                transient_pa,
                transient_tau_s,
            } => {
                positive("setpoint_pa", setpoint_pa, 35.0e6)?;
                positive("band_pa", band_pa, setpoint_pa / 2.0)?;
                positive("pump_rate_pa_s", pump_rate_pa_s, 1.0e9)?;
                non_negative("decay_pa_s", decay_pa_s, pump_rate_pa_s)?;
                non_negative("drop_pa_per_m3", drop_pa_per_m3, 1.0e15)?;
                non_negative("transient_pa", transient_pa, band_pa * 10.0)?;
                positive("transient_tau_s", transient_tau_s, 10.0)
            }
        }
    }

    /// Nominal supply pressure (what a designer reads off the set point), Pa.
    pub fn nominal_pa(&self) -> f64 {
        match *self {
            HpuParams::Constant { ps_pa } => ps_pa,
            HpuParams::BangBang { setpoint_pa, .. } => setpoint_pa,
        }
    }

    /// State at power-up: at the set point, pump off.
    pub fn initial(&self) -> HpuState {
        HpuState {
            p_pa: self.nominal_pa(),
            pump_on: false,
            transient_pa: 0.0,
            pump_failed: false,
        }
    }

    /// Supply pressure the valves see now, Pa.
    #[inline]
    pub fn supply(&self, st: &HpuState) -> f64 {
        (st.p_pa + st.transient_pa).max(0.0)
    }

    /// Advance by `dt` while the valves draw `flow_m3_s` (sum of |q|).
    pub fn step(&self, st: &mut HpuState, flow_m3_s: f64, dt: f64) {
        let HpuParams::BangBang {
            setpoint_pa,
            band_pa,
            pump_rate_pa_s,
            decay_pa_s,
            drop_pa_per_m3,
            transient_pa,
            transient_tau_s,
        } = *self
        else {
            return;
        };
        if st.pump_failed || (st.pump_on && st.p_pa >= setpoint_pa + band_pa) {
            st.pump_on = false;
        } else if !st.pump_on && !st.pump_failed && st.p_pa <= setpoint_pa - band_pa {
            st.pump_on = true;
            st.transient_pa = transient_pa;
        }
        let pump = if st.pump_on { pump_rate_pa_s } else { 0.0 };
        st.p_pa += (pump - decay_pa_s - drop_pa_per_m3 * flow_m3_s.abs()) * dt;
        st.p_pa = st.p_pa.max(0.0);
        st.transient_pa *= (-dt / transient_tau_s).exp();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::units::psi;

    fn vehicle() -> HpuParams {
        HpuParams::BangBang {
            setpoint_pa: psi(1200.0),
            band_pa: psi(50.0),
            pump_rate_pa_s: psi(200.0),
            decay_pa_s: psi(25.0),
            drop_pa_per_m3: 0.0,
            transient_pa: psi(30.0),
            transient_tau_s: 0.05,
        }
    }

    #[test]
    fn regulates_within_band_and_decays_slowly() {
        let h = vehicle();
        h.validate().unwrap();
        let mut st = h.initial();
        let (mut lo, mut hi) = (f64::MAX, f64::MIN);
        let mut t_first_on = None;
        for k in 0..400_000 {
            h.step(&mut st, 0.0, 1e-4);
            lo = lo.min(st.p_pa);
            hi = hi.max(st.p_pa);
            if st.pump_on && t_first_on.is_none() {
                t_first_on = Some(k as f64 * 1e-4);
            }
        }
        // "a pressure drop of 100 psi takes several seconds": 50 psi down from the set point
        let t_on = t_first_on.unwrap();
        assert!((1.5..5.0).contains(&t_on), "{t_on}");
        assert!(lo > psi(1149.0) && hi < psi(1251.0), "{lo} {hi}");
    }

    #[test]
    fn constant_source_never_moves() {
        let h = HpuParams::Constant { ps_pa: 8.27e6 };
        let mut st = h.initial();
        h.step(&mut st, 1.0, 1.0);
        assert_eq!(h.supply(&st), 8.27e6);
    }

    #[test]
    fn band_must_fit_the_setpoint() {
        let HpuParams::BangBang { .. } = vehicle() else {
            unreachable!()
        };
        let mut bad = vehicle();
        if let HpuParams::BangBang { band_pa, .. } = &mut bad {
            *band_pa = -1.0;
        }
        assert_eq!(bad.validate().unwrap_err().field, "band_pa");
    }
}
