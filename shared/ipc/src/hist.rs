//! A fixed-size latency histogram: allocated once before the loop, `record` is a bounds check and
//! an increment (no allocation, no lock), percentiles are read at the end.
//!
//! Buckets: 100 ns wide up to 100 µs, then 10 µs wide up to 10 ms; anything above goes to an
//! overflow count (the exact maximum is kept separately).

const FINE_NS: u64 = 100;
const FINE_N: usize = 1000; // 0 .. 100 µs
const COARSE_NS: u64 = 10_000;
const COARSE_N: usize = 990; // 100 µs .. 10 ms

/// A latency histogram in nanoseconds.
#[derive(Debug, Clone)]
pub struct Histogram {
    counts: Box<[u32]>,
    over: u64,
    n: u64,
    max: u64,
    min: u64,
    sum: u128,
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

/// Percentiles of a [`Histogram`], µs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Percentiles {
    pub count: u64,
    pub min_us: f64,
    pub mean_us: f64,
    pub p50_us: f64,
    pub p90_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
}

impl Histogram {
    pub fn new() -> Self {
        Histogram {
            counts: vec![0u32; FINE_N + COARSE_N].into_boxed_slice(),
            over: 0,
            n: 0,
            max: 0,
            min: u64::MAX,
            sum: 0,
        }
    }

    /// Records one value, ns. Allocation-free.
    #[inline]
    pub fn record(&mut self, ns: u64) {
        self.n += 1;
        self.sum += ns as u128;
        self.max = self.max.max(ns);
        self.min = self.min.min(ns);
        let i = if ns < FINE_NS * FINE_N as u64 {
            (ns / FINE_NS) as usize
        } else {
            FINE_N + ((ns - FINE_NS * FINE_N as u64) / COARSE_NS) as usize
        };
        match self.counts.get_mut(i) {
            Some(c) => *c = c.saturating_add(1),
            None => self.over += 1,
        }
    }

    pub fn count(&self) -> u64 {
        self.n
    }

    pub fn max_ns(&self) -> u64 {
        self.max
    }

    /// Upper edge of the bucket holding quantile `q` (0..=1), ns.
    pub fn quantile_ns(&self, q: f64) -> u64 {
        if self.n == 0 {
            return 0;
        }
        let rank = ((q * self.n as f64).ceil() as u64).clamp(1, self.n);
        let mut seen = 0u64;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += c as u64;
            if seen >= rank {
                let upper = if i < FINE_N {
                    (i as u64 + 1) * FINE_NS
                } else {
                    FINE_NS * FINE_N as u64 + (i - FINE_N + 1) as u64 * COARSE_NS
                };
                return upper.min(self.max);
            }
        }
        self.max
    }

    pub fn percentiles(&self) -> Percentiles {
        if self.n == 0 {
            return Percentiles::default();
        }
        let us = |ns: u64| ns as f64 / 1e3;
        Percentiles {
            count: self.n,
            min_us: us(self.min),
            mean_us: self.sum as f64 / self.n as f64 / 1e3,
            p50_us: us(self.quantile_ns(0.5)),
            p90_us: us(self.quantile_ns(0.9)),
            p99_us: us(self.quantile_ns(0.99)),
            p999_us: us(self.quantile_ns(0.999)),
            max_us: us(self.max),
        }
    }
}

impl Percentiles {
    /// `{"count":..,"p50_us":..}` (hand-written to keep reach-ipc free of serde).
    pub fn to_json(&self) -> String {
        format!(
            "{{\"count\":{},\"min_us\":{:.3},\"mean_us\":{:.3},\"p50_us\":{:.3},\"p90_us\":{:.3},\
             \"p99_us\":{:.3},\"p999_us\":{:.3},\"max_us\":{:.3}}}",
            self.count,
            self.min_us,
            self.mean_us,
            self.p50_us,
            self.p90_us,
            self.p99_us,
            self.p999_us,
            self.max_us
        )
    }
}

impl std::fmt::Display for Percentiles {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "n={} p50={:.1}µs p99={:.1}µs p99.9={:.1}µs max={:.1}µs",
            self.count, self.p50_us, self.p99_us, self.p999_us, self.max_us
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles() {
        let mut h = Histogram::new();
        for i in 1..=1000u64 {
            h.record(i * 1000); // 1 µs .. 1 ms
        }
        let p = h.percentiles();
        assert_eq!(p.count, 1000);
        assert!((p.p50_us - 500.0).abs() <= 10.0, "{p:?}");
        assert!((p.max_us - 1000.0).abs() < 1e-9);
        h.record(50_000_000);
        assert_eq!(h.max_ns(), 50_000_000);
    }
}
