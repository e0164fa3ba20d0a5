//! Fixed-size latency histograms for the control cycle's phases (wake-up latency, receive
//! wait, compute, send): 10 us buckets to 10 ms plus an overflow bucket, with min, max and
//! count; percentiles are read off the buckets. No allocation, `Copy`, so the control thread
//! can hand a snapshot over by value.

use std::time::Duration;

/// Bucket width, ns.
pub const BUCKET_NS: u64 = 10_000;
/// Buckets (the last one collects everything from 10 ms up).
pub const BUCKETS: usize = 1001;

/// A latency histogram.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Histogram {
    counts: [u32; BUCKETS],
    /// Samples.
    pub n: u64,
    /// Smallest, ns.
    pub min_ns: u64,
    /// Largest, ns.
    pub max_ns: u64,
    sum_ns: u64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self {
            counts: [0; BUCKETS],
            n: 0,
            min_ns: u64::MAX,
            max_ns: 0,
            sum_ns: 0,
        }
    }
}

impl Histogram {
    /// Add one sample.
    #[inline]
    pub fn record(&mut self, d: Duration) {
        let ns = u64::try_from(d.as_nanos()).unwrap_or(u64::MAX);
        let b = ((ns / BUCKET_NS) as usize).min(BUCKETS - 1);
        self.counts[b] = self.counts[b].saturating_add(1);
        self.n += 1;
        self.min_ns = self.min_ns.min(ns);
        self.max_ns = self.max_ns.max(ns);
        self.sum_ns = self.sum_ns.saturating_add(ns);
    }

    /// The `q` quantile (0..=1), ns: the upper edge of its bucket (the max for the top one).
    pub fn quantile_ns(&self, q: f64) -> u64 {
        if self.n == 0 {
            return 0;
        }
        let want = ((q.clamp(0.0, 1.0) * self.n as f64).ceil() as u64).max(1);
        let mut seen = 0u64;
        for (b, &c) in self.counts.iter().enumerate() {
            seen += u64::from(c);
            if seen >= want {
                if b == BUCKETS - 1 {
                    return self.max_ns;
                }
                return ((b as u64 + 1) * BUCKET_NS).min(self.max_ns);
            }
        }
        self.max_ns
    }

    /// Mean, ns.
    pub fn mean_ns(&self) -> u64 {
        self.sum_ns.checked_div(self.n).unwrap_or(0)
    }
}

/// The four phase histograms of the control cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CycleTiming {
    /// Wake-up latency: actual wake-up minus the deadline.
    pub wake: Histogram,
    /// SYNC sent to last node frame in (or the deadline).
    pub receive: Histogram,
    /// Checks, estimation, control, gate, encoding.
    pub compute: Histogram,
    /// Sending the valve commands (and heartbeat).
    pub send: Histogram,
    /// Cycles skipped because the previous one overran.
    pub overruns: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_and_extremes() {
        let mut h = Histogram::default();
        for us in 1..=100u64 {
            h.record(Duration::from_micros(us));
        }
        assert_eq!((h.n, h.min_ns, h.max_ns), (100, 1000, 100_000));
        // the upper edge of the bucket holding the 50th sample (50 us is in [50, 60))
        assert_eq!(h.quantile_ns(0.5), 60_000);
        assert_eq!(h.quantile_ns(0.99), 100_000);
        assert_eq!(h.mean_ns(), 50_500);
        h.record(Duration::from_secs(1));
        assert_eq!(h.quantile_ns(1.0), 1_000_000_000);
        assert_eq!(Histogram::default().quantile_ns(0.5), 0);
    }
}
