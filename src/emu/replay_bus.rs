//! A recorded bus: the node frames the emulator answered to each `SYNC` of a lock-step run,
//! played back cycle by cycle to whatever asks (benches of the daemon's loop: compute time,
//! wake-up latency and allocations without a plant in the loop; replay tests). Recording
//! allocates; playback does not (the queue is allocated once, frames are `Copy`). Cycle `k`
//! of playback answers with recorded cycle `k mod n`, `n` a multiple of 16 so the alive
//! counters stay right across the wrap.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use crate::can::bus::{BusError, CanBus, RxEvent};
use crate::can::codec::id;
use crate::can::Frame;
use crate::daemon::cycle::{run, Control, Daemon, LockstepClock, Params};
use crate::daemon::inputs::LISTEN_IDS;

use super::{Emulator, LocalBus};

/// Node frames per cycle, recorded.
#[derive(Debug, Clone)]
pub struct ReplayBus {
    cycles: Vec<Vec<Frame>>,
    next: usize,
    queue: VecDeque<Frame>,
    /// Frames the loop sent.
    pub sent: u64,
}

impl ReplayBus {
    /// Record `cycles` (rounded up to a multiple of 16) cycles of `params` against `emu` in
    /// lock-step.
    pub fn record(emu: Emulator, params: &Params, cycles: usize) -> Self {
        let n = cycles.div_ceil(16).max(1) * 16;
        let mut bus = LocalBus::new(emu);
        bus.record = true;
        let mut d = Daemon::new(Box::new(params.clone()), Instant::now());
        let mut clock = LockstepClock {
            timeout: Duration::from_millis(1),
        };
        let ctl = Control::default();
        let s = run(&mut d, &mut bus, &mut clock, &mut (), &ctl, Some(n as u64));
        assert_eq!(s.last.bus.errors(), 0, "the in-process bus does not fail");
        let mut out: Vec<Vec<Frame>> = Vec::with_capacity(n + 1);
        for f in bus.trace {
            if f.id() == id::SYNC {
                out.push(Vec::new());
            } else if LISTEN_IDS.contains(&f.id()) {
                if let Some(c) = out.last_mut() {
                    c.push(f);
                }
            }
        }
        out.truncate(n);
        Self::new(out)
    }

    /// Play back these cycles.
    pub fn new(cycles: Vec<Vec<Frame>>) -> Self {
        let most = cycles.iter().map(Vec::len).max().unwrap_or(0);
        Self {
            cycles,
            next: 0,
            queue: VecDeque::with_capacity(most.max(1)),
            sent: 0,
        }
    }

    /// Recorded cycles.
    pub fn len(&self) -> usize {
        self.cycles.len()
    }

    /// No cycles recorded.
    pub fn is_empty(&self) -> bool {
        self.cycles.is_empty()
    }
}

impl CanBus for ReplayBus {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        self.sent += 1;
        if frame.id() == id::SYNC && !self.cycles.is_empty() {
            self.queue.clear();
            let c = &self.cycles[self.next % self.cycles.len()];
            self.queue.extend(c.iter().copied());
            self.next += 1;
        }
        Ok(())
    }

    fn recv(&mut self, _deadline: Instant) -> Result<Option<RxEvent>, BusError> {
        Ok(self.queue.pop_front().map(RxEvent::untimed))
    }

    fn drain(&mut self) -> Result<usize, BusError> {
        let n = self.queue.len();
        self.queue.clear();
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daemon::config::Config;
    use crate::daemon::cycle::run_cycle;
    use crate::daemon::fault::Requests;
    use crate::emu::EmuConfig;
    use crate::model::presets;

    fn setup() -> (Params, Emulator) {
        let cfg = Config::from_toml(include_str!("../../systemd/finforced.toml"), "t").unwrap();
        let emu = Emulator::new(presets::load("vcuuv").unwrap(), EmuConfig::lockstep(1));
        (Params::build(&cfg).unwrap(), emu)
    }

    #[test]
    fn a_replay_feeds_a_healthy_loop_past_its_wrap() {
        let (p, emu) = setup();
        let mut bus = ReplayBus::record(emu, &p, 40);
        assert_eq!(bus.len(), 48);
        let mut d = Daemon::new(Box::new(p), Instant::now());
        let mut clock = LockstepClock {
            timeout: Duration::from_millis(1),
        };
        let t = Instant::now();
        for _ in 0..100 {
            let r = run_cycle(
                &mut d,
                &mut bus,
                &mut clock,
                &mut (),
                Requests::default(),
                t,
                false,
            );
            assert!(r.healthy, "cycle {}", r.state.cycle);
        }
        assert_eq!(
            bus.sent,
            100 * 3 + 3,
            "SYNC and two valve frames a cycle, heartbeat every 40th"
        );
    }
}
