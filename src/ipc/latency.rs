//! Cross-process latency of the state stream: CLOCK_MONOTONIC at receive minus the
//! publisher's stamp ([`super::CycleState::published_mono_ns`]), in a fixed histogram of
//! 1 us buckets to 10 ms plus an overflow bucket (allocated once). finlog reports it when it
//! stops; the benchmark reads it from there.

/// Buckets of 1 us (the last collects everything from 10 ms up).
pub const BUCKETS: usize = 10_001;

/// A latency histogram, 1 us resolution.
#[derive(Debug, Clone)]
pub struct LatencyHist {
    counts: Vec<u64>,
    /// Samples.
    pub n: u64,
    /// Largest, ns.
    pub max_ns: u64,
}

impl Default for LatencyHist {
    fn default() -> Self {
        Self {
            counts: vec![0; BUCKETS],
            n: 0,
            max_ns: 0,
        }
    }
}

impl LatencyHist {
    /// Add one latency.
    pub fn record(&mut self, ns: u64) {
        let b = ((ns / 1000) as usize).min(BUCKETS - 1);
        self.counts[b] += 1;
        self.n += 1;
        self.max_ns = self.max_ns.max(ns);
    }

    /// Receive now a sample published at `published_mono_ns` (0: not stamped, ignored).
    pub fn record_since(&mut self, published_mono_ns: u64) {
        if published_mono_ns > 0 {
            let now = crate::daemon::rt::monotonic_now_ns();
            self.record(now.saturating_sub(published_mono_ns));
        }
    }

    /// The `q` quantile, us: the upper edge of its bucket, at most the max.
    pub fn quantile_us(&self, q: f64) -> f64 {
        if self.n == 0 {
            return 0.0;
        }
        let want = ((q.clamp(0.0, 1.0) * self.n as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (b, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= want && b + 1 < BUCKETS {
                return ((b + 1) as f64).min(self.max_ns as f64 / 1000.0);
            }
        }
        self.max_ns as f64 / 1000.0
    }

    /// `p50 A us, p99 B us, max C us`.
    pub fn summary(&self) -> String {
        format!(
            "p50 {:.0} us, p99 {:.0} us, max {:.0} us",
            self.quantile_us(0.5),
            self.quantile_us(0.99),
            self.max_ns as f64 / 1000.0
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_read_off_1_us_buckets() {
        let mut h = LatencyHist::default();
        for us in 1..=100u64 {
            h.record(us * 1000 - 500);
        }
        assert_eq!(h.quantile_us(0.5), 50.0);
        assert_eq!(h.quantile_us(0.99), 99.0);
        assert_eq!(h.max_ns, 99_500);
        assert_eq!(h.quantile_us(1.0), 99.5);
        h.record(60_000_000_000);
        assert_eq!(
            h.quantile_us(1.0),
            60_000_000.0,
            "the overflow bucket reports the max"
        );
        assert!(h.summary().starts_with("p50 51 us"), "{}", h.summary());
        h.record_since(0);
        assert_eq!(h.n, 101, "unstamped samples are not latencies");
    }
}
