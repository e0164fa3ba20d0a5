//! The emulator's I/O loop: receive from the bus, hand frames to the [`Emulator`], send its
//! answers (late ones when a `delay` fault says so), and in real-time mode advance the plant
//! with the wall clock between frames. Stops when `stop` is set (SIGINT/SIGTERM in `finsim`).

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::emulator::{EmuStats, Emulator};
use crate::can::bus::{BusError, CanBus, RxEvent};
use crate::can::Frame;

/// Identifiers the emulator listens to.
pub const LISTEN_IDS: [u16; 4] = [
    crate::can::codec::id::SYNC,
    crate::can::codec::id::VALVE_CMD[0],
    crate::can::codec::id::VALVE_CMD[1],
    crate::can::codec::id::FINFORCED_STATUS,
];

/// What the loop saw besides the emulator's own counters.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ServeStats {
    /// The emulator's counters.
    pub emu: EmuStats,
    /// Error frames received.
    pub error_frames: u64,
    /// Sends refused because the transmit queue was full.
    pub tx_full: u64,
}

/// Serve `bus` until `stop`. `lockstep` only changes how often the loop wakes when idle.
pub fn serve<B: CanBus>(
    emu: &mut Emulator,
    bus: &mut B,
    lockstep: bool,
    stop: &AtomicBool,
) -> Result<ServeStats, BusError> {
    let origin = Instant::now();
    let idle = if lockstep {
        Duration::from_millis(50)
    } else {
        Duration::from_millis(1)
    };
    let mut late: Vec<(Instant, Frame)> = Vec::with_capacity(64);
    let mut stats = ServeStats::default();
    while !stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        let mut deadline = now + idle;
        if let Some(&(t, _)) = late.iter().min_by_key(|(t, _)| *t) {
            deadline = deadline.min(t);
        }
        match bus.recv(deadline)? {
            Some(RxEvent::Frame(rx)) => {
                let at = Instant::now();
                if let Some(reply) = emu.on_frame(&rx.frame, secs(origin, at)) {
                    for out in reply.into_iter().flatten() {
                        if out.delay_s > 0.0 {
                            late.push((at + Duration::from_secs_f64(out.delay_s), out.frame));
                        } else {
                            send(bus, &out.frame, &mut stats)?;
                        }
                    }
                }
            }
            Some(RxEvent::Error(_)) => stats.error_frames += 1,
            None => {}
        }
        let now = Instant::now();
        let mut i = 0;
        while i < late.len() {
            if late[i].0 <= now {
                let (_, f) = late.swap_remove(i);
                send(bus, &f, &mut stats)?;
            } else {
                i += 1;
            }
        }
        emu.advance(secs(origin, now));
    }
    stats.emu = emu.stats();
    Ok(stats)
}

fn secs(origin: Instant, t: Instant) -> f64 {
    (t - origin).as_secs_f64()
}

fn send<B: CanBus>(bus: &mut B, f: &Frame, stats: &mut ServeStats) -> Result<(), BusError> {
    match bus.send(f) {
        Ok(()) => Ok(()),
        Err(BusError::TxQueueFull { .. }) => {
            stats.tx_full += 1;
            Ok(())
        }
        Err(e) => Err(e),
    }
}
