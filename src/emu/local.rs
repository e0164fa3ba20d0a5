//! An [`Emulator`] behind the [`CanBus`] trait, in the same process: every frame sent goes to
//! the emulator at once and its answers queue up for receiving, as on a bus that is never
//! late. Lock-step only (the emulator's time is its SYNC count). For tests of anything that
//! talks to the vehicle, without a kernel CAN interface; `finsim can` on vcan0 is the real one.

use std::collections::VecDeque;
use std::time::Instant;

use super::emulator::Emulator;
use crate::can::bus::{BusError, CanBus, RxEvent};
use crate::can::Frame;

/// The emulator as a bus.
#[derive(Debug)]
pub struct LocalBus {
    emu: Emulator,
    rx: VecDeque<Frame>,
    /// Every frame that crossed the bus, both directions, in order.
    pub trace: Vec<Frame>,
    /// Keep [`Self::trace`].
    pub record: bool,
}

impl LocalBus {
    /// A bus with `emu` on the far side.
    pub fn new(emu: Emulator) -> Self {
        Self {
            emu,
            rx: VecDeque::with_capacity(16),
            trace: Vec::new(),
            record: false,
        }
    }

    /// The emulator.
    pub fn emulator(&self) -> &Emulator {
        &self.emu
    }

    /// The emulator, to change its time (tests of overruns: [`Emulator::skip_periods`]).
    pub fn emulator_mut(&mut self) -> &mut Emulator {
        &mut self.emu
    }
}

impl CanBus for LocalBus {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        if self.record {
            self.trace.push(*frame);
        }
        let t = self.emu.time();
        if let Some(reply) = self.emu.on_frame(frame, t) {
            for out in reply.into_iter().flatten() {
                if self.record {
                    self.trace.push(out.frame);
                }
                self.rx.push_back(out.frame);
            }
        }
        Ok(())
    }

    fn recv(&mut self, _deadline: Instant) -> Result<Option<RxEvent>, BusError> {
        Ok(self.rx.pop_front().map(RxEvent::untimed))
    }

    fn drain(&mut self) -> Result<usize, BusError> {
        let n = self.rx.len();
        self.rx.clear();
        Ok(n)
    }
}
