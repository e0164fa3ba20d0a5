//! The daemon's fault logic, a pure state machine (the safety rules, after openpilot's
//! panda): a link whose inputs fail `input_fail_cycles` consecutive cycles latches a fault and
//! its valve goes neutral; HPU pressure below the threshold (or an HPU frame failing as long)
//! faults every link; a tracking error beyond the limit for `tracking_cycles` faults the link;
//! a tripped valve watchdog faults it at once; the e-stop blocks every link. Faults stay
//! latched until an explicit reset, and a reset only clears a link whose inputs are healthy in
//! that same cycle. No allocation, no clock: the caller feeds one [`CycleHealth`] per cycle.

use crate::model::N_LINKS;

pub use crate::contract::FaultCode;

/// Thresholds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FaultParams {
    /// Consecutive failed cycles before a link (or the HPU) faults.
    pub input_fail_cycles: u32,
    /// Consecutive cycles beyond the tracking limit before a link faults.
    pub tracking_cycles: u32,
}

/// What the checks found this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CycleHealth {
    /// Per link: the first failed check of its sensor frame, if any.
    pub link: [Option<FaultCode>; N_LINKS],
    /// The HPU frame failed, or its pressure is below the threshold.
    pub hpu: Option<FaultCode>,
    /// Per link: tracking error beyond the limit (force and spring modes only).
    pub tracking: [bool; N_LINKS],
    /// Per link: the valve driver reports its watchdog tripped.
    pub valve_watchdog: [bool; N_LINKS],
    /// The valve driver's status frame failed its checks (or did not come).
    pub valve: Option<FaultCode>,
    /// Per link: the driver reports the spool inactive although the last command enabled it.
    pub spool_inactive: [bool; N_LINKS],
    /// Per link: its computation produced a non-finite number last cycle.
    pub non_finite: [bool; N_LINKS],
}

/// Operator requests for this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Requests {
    /// Latch the e-stop.
    pub estop: bool,
    /// Reset these links (bit n = link n); all four also clears the e-stop.
    pub reset: u8,
}

/// One link's fault state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkFault {
    /// Driving; `bad` consecutive failed cycles so far.
    Healthy {
        /// Consecutive failed input cycles.
        bad: u32,
        /// Consecutive cycles beyond the tracking limit.
        tracking: u32,
    },
    /// Valve neutral until a reset with healthy inputs.
    Latched(FaultCode),
}

/// What changed this cycle, for the log (handed over, never printed on the control thread).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Transitions {
    /// Links that latched a fault this cycle.
    pub latched: [Option<FaultCode>; N_LINKS],
    /// Links a reset cleared.
    pub cleared: [bool; N_LINKS],
    /// Links a reset could not clear (inputs still failing).
    pub refused: [bool; N_LINKS],
    /// E-stop latched this cycle.
    pub estop_latched: bool,
    /// E-stop cleared this cycle.
    pub estop_cleared: bool,
}

/// Every link's fault state, the HPU debounce and the e-stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Supervisor {
    params: FaultParams,
    links: [LinkFault; N_LINKS],
    hpu_bad: u32,
    valve_bad: u32,
    spool_bad: [u32; N_LINKS],
    estop: bool,
}

const HEALTHY: LinkFault = LinkFault::Healthy {
    bad: 0,
    tracking: 0,
};

impl Supervisor {
    /// All links healthy, no e-stop.
    pub fn new(params: FaultParams) -> Self {
        Self {
            params,
            links: [HEALTHY; N_LINKS],
            hpu_bad: 0,
            valve_bad: 0,
            spool_bad: [0; N_LINKS],
            estop: false,
        }
    }

    /// New thresholds (a reloaded config); the state is kept.
    pub fn set_params(&mut self, params: FaultParams) {
        self.params = params;
    }

    /// Link `n`'s state.
    pub fn link(&self, n: usize) -> LinkFault {
        self.links[n]
    }

    /// E-stop latched.
    pub fn estop(&self) -> bool {
        self.estop
    }

    /// May link `n` drive its valve?
    pub fn allowed(&self, n: usize) -> bool {
        !self.estop && matches!(self.links[n], LinkFault::Healthy { .. })
    }

    /// The fault of link `n`, the e-stop counting as one.
    pub fn code(&self, n: usize) -> Option<FaultCode> {
        match self.links[n] {
            LinkFault::Latched(c) => Some(c),
            LinkFault::Healthy { .. } if self.estop => Some(FaultCode::EStop),
            LinkFault::Healthy { .. } => None,
        }
    }

    /// One cycle.
    pub fn step(&mut self, h: &CycleHealth, req: Requests) -> Transitions {
        let mut tr = Transitions::default();
        self.hpu_bad = debounce(self.hpu_bad, h.hpu.is_some());
        let hpu_fault = (self.hpu_bad >= self.params.input_fail_cycles)
            .then_some(h.hpu)
            .flatten();
        self.valve_bad = debounce(self.valve_bad, h.valve.is_some());
        let valve_fault = self.valve_bad >= self.params.input_fail_cycles;
        for n in 0..N_LINKS {
            self.spool_bad[n] = debounce(self.spool_bad[n], h.spool_inactive[n]);
            self.links[n] = match self.links[n] {
                LinkFault::Healthy { bad, tracking } => {
                    let bad = debounce(bad, h.link[n].is_some());
                    let tracking = debounce(tracking, h.tracking[n]);
                    match self.first_fault(n, h, (bad, tracking), hpu_fault, valve_fault) {
                        Some(c) => {
                            tr.latched[n] = Some(c);
                            LinkFault::Latched(c)
                        }
                        None => LinkFault::Healthy { bad, tracking },
                    }
                }
                LinkFault::Latched(c) if req.reset & (1 << n) != 0 => {
                    if healthy_now(h, n) {
                        tr.cleared[n] = true;
                        HEALTHY
                    } else {
                        tr.refused[n] = true;
                        LinkFault::Latched(c)
                    }
                }
                latched => latched,
            };
        }
        self.step_estop(req, &mut tr);
        tr
    }

    /// The fault a healthy link `n` latches this cycle, if any, in order of precedence, from
    /// its debounced (input, tracking) counts and the HPU's and the valve driver's faults.
    fn first_fault(
        &self,
        n: usize,
        h: &CycleHealth,
        (bad, tracking): (u32, u32),
        hpu_fault: Option<FaultCode>,
        valve_fault: bool,
    ) -> Option<FaultCode> {
        if h.non_finite[n] {
            Some(FaultCode::NonFinite)
        } else if h.valve_watchdog[n] {
            Some(FaultCode::ValveWatchdog)
        } else if bad >= self.params.input_fail_cycles {
            h.link[n]
        } else if let Some(c) = hpu_fault {
            Some(c)
        } else if valve_fault {
            Some(FaultCode::ValveDriverSilent)
        } else if self.spool_bad[n] >= self.params.input_fail_cycles {
            Some(FaultCode::SpoolInactive)
        } else if tracking >= self.params.tracking_cycles {
            Some(FaultCode::TrackingLimit)
        } else {
            None
        }
    }

    /// Latch the e-stop on request, or clear it on a reset of all four links without one.
    fn step_estop(&mut self, req: Requests, tr: &mut Transitions) {
        if req.estop && !self.estop {
            self.estop = true;
            tr.estop_latched = true;
        } else if self.estop && req.reset == 0x0F && !req.estop {
            self.estop = false;
            tr.estop_cleared = true;
        }
    }
}

/// A consecutive-cycle count: one more (saturating) while `failing`, back to 0 otherwise.
#[inline]
fn debounce(count: u32, failing: bool) -> u32 {
    if failing {
        count.saturating_add(1)
    } else {
        0
    }
}

/// Whether link `n`'s inputs are healthy this cycle (what a reset needs to clear it).
#[inline]
fn healthy_now(h: &CycleHealth, n: usize) -> bool {
    h.link[n].is_none()
        && !h.non_finite[n]
        && h.hpu.is_none()
        && !h.valve_watchdog[n]
        && h.valve.is_none()
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: FaultParams = FaultParams {
        input_fail_cycles: 2,
        tracking_cycles: 3,
    };

    fn bad(n: usize, c: FaultCode) -> CycleHealth {
        let mut h = CycleHealth::default();
        h.link[n] = Some(c);
        h
    }

    const OK: CycleHealth = CycleHealth {
        link: [None; N_LINKS],
        hpu: None,
        tracking: [false; N_LINKS],
        valve_watchdog: [false; N_LINKS],
        valve: None,
        spool_inactive: [false; N_LINKS],
        non_finite: [false; N_LINKS],
    };
    const NONE: Requests = Requests {
        estop: false,
        reset: 0,
    };

    #[test]
    fn healthy_stays_healthy() {
        let mut s = Supervisor::new(P);
        for _ in 0..10 {
            assert_eq!(s.step(&OK, NONE), Transitions::default());
        }
        assert!((0..4).all(|n| s.allowed(n)));
    }

    #[test]
    fn a_non_finite_computation_faults_its_link_at_once() {
        let mut s = Supervisor::new(P);
        let mut h = OK;
        h.non_finite[1] = true;
        s.step(&h, NONE);
        assert_eq!(s.code(1), Some(FaultCode::NonFinite));
        assert!([0, 2, 3].iter().all(|&n| s.allowed(n)));
        s.step(
            &h,
            Requests {
                estop: false,
                reset: 1 << 1,
            },
        );
        assert!(!s.allowed(1), "refused while it persists");
        s.step(
            &OK,
            Requests {
                estop: false,
                reset: 1 << 1,
            },
        );
        assert!(s.allowed(1));
    }

    #[test]
    fn a_silent_valve_driver_faults_every_link_and_an_inactive_spool_its_own() {
        let mut s = Supervisor::new(P);
        let silent = CycleHealth {
            valve: Some(FaultCode::SensorMissing),
            ..OK
        };
        for _ in 1..P.input_fail_cycles {
            s.step(&silent, NONE);
        }
        assert!(
            (0..N_LINKS).all(|n| s.allowed(n)),
            "tolerated up to the limit"
        );
        s.step(&silent, NONE);
        assert!((0..N_LINKS).all(|n| s.code(n) == Some(FaultCode::ValveDriverSilent)));
        // a reset is refused while it stays silent, accepted once it speaks
        s.step(
            &silent,
            Requests {
                estop: false,
                reset: 0x0F,
            },
        );
        assert!((0..N_LINKS).all(|n| !s.allowed(n)));
        s.step(
            &OK,
            Requests {
                estop: false,
                reset: 0x0F,
            },
        );
        assert!((0..N_LINKS).all(|n| s.allowed(n)));

        let mut inactive = OK;
        inactive.spool_inactive[2] = true;
        for _ in 0..P.input_fail_cycles {
            s.step(&inactive, NONE);
        }
        assert_eq!(s.code(2), Some(FaultCode::SpoolInactive));
        assert!([0, 1, 3].iter().all(|&n| s.allowed(n)));
    }

    #[test]
    fn one_bad_cycle_is_tolerated_and_forgotten() {
        let mut s = Supervisor::new(P);
        s.step(&bad(1, FaultCode::BadCrc), NONE);
        assert_eq!(
            s.link(1),
            LinkFault::Healthy {
                bad: 1,
                tracking: 0
            }
        );
        assert!(s.allowed(1));
        s.step(&OK, NONE);
        assert_eq!(s.link(1), HEALTHY);
        s.step(&bad(1, FaultCode::BadCrc), NONE);
        assert!(s.allowed(1), "not consecutive");
    }

    #[test]
    fn n_consecutive_bad_cycles_latch_with_the_last_code() {
        let mut s = Supervisor::new(P);
        s.step(&bad(2, FaultCode::SensorMissing), NONE);
        let tr = s.step(&bad(2, FaultCode::CounterStuck), NONE);
        assert_eq!(
            tr.latched,
            [None, None, Some(FaultCode::CounterStuck), None]
        );
        assert!(!s.allowed(2) && s.allowed(0) && s.allowed(1) && s.allowed(3));
        assert_eq!(s.code(2), Some(FaultCode::CounterStuck));
    }

    #[test]
    fn latched_stays_latched_without_reset_even_when_healthy() {
        let mut s = Supervisor::new(P);
        s.step(&bad(0, FaultCode::OutOfRange), NONE);
        s.step(&bad(0, FaultCode::OutOfRange), NONE);
        for _ in 0..10 {
            s.step(&OK, NONE);
        }
        assert_eq!(s.link(0), LinkFault::Latched(FaultCode::OutOfRange));
    }

    #[test]
    fn reset_clears_only_with_healthy_inputs() {
        let mut s = Supervisor::new(P);
        s.step(&bad(3, FaultCode::SensorLate), NONE);
        s.step(&bad(3, FaultCode::SensorLate), NONE);
        let r = Requests {
            estop: false,
            reset: 1 << 3,
        };
        let tr = s.step(&bad(3, FaultCode::SensorLate), r);
        assert!(tr.refused[3] && !s.allowed(3));
        let tr = s.step(&OK, r);
        assert!(tr.cleared[3] && s.allowed(3));
        assert_eq!(s.link(3), HEALTHY);
    }

    #[test]
    fn reset_of_one_link_leaves_the_others() {
        let mut s = Supervisor::new(P);
        let mut h = OK;
        h.link = [Some(FaultCode::BadCrc); N_LINKS];
        s.step(&h, NONE);
        s.step(&h, NONE);
        s.step(
            &OK,
            Requests {
                estop: false,
                reset: 0b0010,
            },
        );
        assert_eq!(
            (0..4).map(|n| s.allowed(n)).collect::<Vec<_>>(),
            [false, true, false, false]
        );
    }

    #[test]
    fn low_hpu_pressure_faults_every_link() {
        let mut s = Supervisor::new(P);
        let h = CycleHealth {
            hpu: Some(FaultCode::HpuLowPressure),
            ..OK
        };
        s.step(&h, NONE);
        assert!((0..4).all(|n| s.allowed(n)), "debounced");
        let tr = s.step(&h, NONE);
        assert_eq!(tr.latched, [Some(FaultCode::HpuLowPressure); N_LINKS]);
        // a reset while the pressure is still low is refused
        let tr = s.step(
            &h,
            Requests {
                estop: false,
                reset: 0x0F,
            },
        );
        assert_eq!(tr.refused, [true; N_LINKS]);
        s.step(
            &OK,
            Requests {
                estop: false,
                reset: 0x0F,
            },
        );
        assert!((0..4).all(|n| s.allowed(n)));
    }

    #[test]
    fn valve_watchdog_faults_at_once() {
        let mut s = Supervisor::new(P);
        let mut h = OK;
        h.valve_watchdog[1] = true;
        let tr = s.step(&h, NONE);
        assert_eq!(tr.latched[1], Some(FaultCode::ValveWatchdog));
    }

    #[test]
    fn tracking_error_faults_after_its_own_count() {
        let mut s = Supervisor::new(P);
        let mut h = OK;
        h.tracking[2] = true;
        s.step(&h, NONE);
        s.step(&h, NONE);
        assert!(s.allowed(2));
        s.step(&OK, NONE);
        s.step(&h, NONE);
        s.step(&h, NONE);
        let tr = s.step(&h, NONE);
        assert_eq!(tr.latched[2], Some(FaultCode::TrackingLimit));
    }

    #[test]
    fn estop_blocks_everything_and_needs_a_full_reset() {
        let mut s = Supervisor::new(P);
        let tr = s.step(
            &OK,
            Requests {
                estop: true,
                reset: 0,
            },
        );
        assert!(tr.estop_latched && (0..4).all(|n| !s.allowed(n)));
        assert_eq!(s.code(0), Some(FaultCode::EStop));
        s.step(
            &OK,
            Requests {
                estop: false,
                reset: 0b0111,
            },
        );
        assert!(s.estop(), "a partial reset does not clear the e-stop");
        let tr = s.step(
            &OK,
            Requests {
                estop: false,
                reset: 0x0F,
            },
        );
        assert!(tr.estop_cleared && (0..4).all(|n| s.allowed(n)));
        // e-stop and reset in the same cycle: the e-stop wins
        s.step(
            &OK,
            Requests {
                estop: true,
                reset: 0x0F,
            },
        );
        assert!(s.estop());
    }
}
