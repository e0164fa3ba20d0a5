//! Test doubles of [`super::bus::CanBus`] shared by the daemon's and the emulator's tests
//! (test builds only).

use std::time::Instant;

use super::bus::{BusError, CanBus, RxEvent};
use super::Frame;

/// A bus that is silent, accepts every frame and counts reopens; the next `fail_reopens`
/// reopens fail.
#[derive(Debug, Default)]
pub struct Reopens {
    /// Reopens asked for.
    pub n: u32,
    /// How many of the next reopens fail.
    pub fail_reopens: u32,
}

impl CanBus for Reopens {
    fn send(&mut self, _: &Frame) -> Result<(), BusError> {
        Ok(())
    }
    fn recv(&mut self, _: Instant) -> Result<Option<RxEvent>, BusError> {
        Ok(None)
    }
    fn drain(&mut self) -> Result<usize, BusError> {
        Ok(0)
    }
    fn reopen(&mut self) -> Result<(), BusError> {
        self.n += 1;
        if self.fail_reopens > 0 {
            self.fail_reopens -= 1;
            return Err(BusError::BadName);
        }
        Ok(())
    }
}
