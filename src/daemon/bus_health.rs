//! What the loop does about bus errors: it never stops for one. Each error is
//! counted by kind ([`BusCounts`], published in the cycle state); a cycle whose SYNC could not
//! be sent or whose frames could not be read is a cycle with missing inputs, and the normal
//! fault logic takes the links down after `input_fail_cycles`. An error that says the
//! interface went down or away (or any unknown one) marks the socket broken; while it is, the
//! socket is reopened about once a second ([`BusHealth::end_cycle`]), and the first cycle
//! without an error clears it. A full transmit queue (`ENOBUFS`: nobody acknowledges) is
//! counted only. No allocation, except in the reopen itself (a broken bus, once a second).

use crate::can::bus::{BusErrorKind, CanBus};
use crate::contract::BusCounts;

/// The bus's error counts and the reopen schedule.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BusHealth {
    /// Counts so far (published).
    pub counts: BusCounts,
    failed_this_cycle: bool,
    erred_this_cycle: bool,
    erred_last_cycle: bool,
    retry_at: u64,
    every: u64,
}

fn bump(c: &mut u32) {
    *c = c.saturating_add(1);
}

impl BusHealth {
    /// Reopen attempts every `every` cycles while broken.
    pub fn new(every: u64) -> Self {
        Self {
            every: every.max(1),
            ..Self::default()
        }
    }

    /// Count one error seen in cycle `cycle`.
    pub fn record(&mut self, kind: BusErrorKind, cycle: u64) {
        self.erred_this_cycle = true;
        let c = &mut self.counts;
        match kind {
            BusErrorKind::TxQueueFull => bump(&mut c.tx_queue_full),
            BusErrorKind::InterfaceDown => bump(&mut c.interface_down),
            BusErrorKind::NoSuchInterface => bump(&mut c.no_interface),
            BusErrorKind::Other => bump(&mut c.other),
        }
        if kind.breaks_the_socket() {
            self.failed_this_cycle = true;
            if c.broken == 0 {
                c.broken = 1;
                // the first reopen a period after the failure: a down-up blip needs none
                self.retry_at = cycle + self.every;
            }
        }
    }

    /// The socket is broken.
    pub fn broken(&self) -> bool {
        self.counts.broken != 0
    }

    /// The last cycle met a bus error of any kind (lock-step paces such cycles: nothing else
    /// would).
    pub fn erred_last_cycle(&self) -> bool {
        self.erred_last_cycle
    }

    /// After cycle `cycle`: a clean cycle clears a broken socket; a broken one is reopened
    /// when its time has come.
    pub fn end_cycle<B: CanBus>(&mut self, bus: &mut B, cycle: u64) {
        let failed = std::mem::take(&mut self.failed_this_cycle);
        self.erred_last_cycle = std::mem::take(&mut self.erred_this_cycle);
        if !self.broken() {
            return;
        }
        if !failed {
            self.counts.broken = 0;
            return;
        }
        if cycle >= self.retry_at {
            self.retry_at = cycle + self.every;
            match bus.reopen() {
                Ok(()) => bump(&mut self.counts.reopened),
                Err(_) => bump(&mut self.counts.reopen_failed),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::can::fake::Reopens;

    #[test]
    fn a_full_queue_is_counted_and_breaks_nothing() {
        let (mut h, mut bus) = (BusHealth::new(400), Reopens::default());
        for k in 0..1000 {
            h.record(BusErrorKind::TxQueueFull, k);
            h.end_cycle(&mut bus, k);
        }
        assert_eq!(h.counts.tx_queue_full, 1000);
        assert!(!h.broken());
        assert_eq!(bus.n, 0);
    }

    #[test]
    fn a_broken_socket_is_reopened_once_a_period_until_a_clean_cycle() {
        let (mut h, mut bus) = (BusHealth::new(400), Reopens::default());
        bus.fail_reopens = 2;
        for k in 0..1500 {
            h.record(BusErrorKind::InterfaceDown, k);
            h.end_cycle(&mut bus, k);
        }
        // at cycles 400, 800, 1200: two failed, one succeeded
        assert_eq!(bus.n, 3);
        assert_eq!((h.counts.reopen_failed, h.counts.reopened), (2, 1));
        assert_eq!(h.counts.interface_down, 1500);
        assert!(h.broken());
        h.end_cycle(&mut bus, 1500);
        assert!(!h.broken());
        assert_eq!(bus.n, 3);
    }

    #[test]
    fn a_short_blip_needs_no_reopen_and_counts_saturate() {
        let (mut h, mut bus) = (BusHealth::new(400), Reopens::default());
        h.record(BusErrorKind::NoSuchInterface, 10);
        h.end_cycle(&mut bus, 10);
        h.end_cycle(&mut bus, 11);
        assert!(!h.broken());
        assert_eq!(bus.n, 0);
        h.counts.other = u32::MAX;
        h.record(BusErrorKind::Other, 12);
        assert_eq!(h.counts.other, u32::MAX);
    }
}
