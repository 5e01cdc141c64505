//! The per-sample histograms of one transport (HdrHistogram, ns), their `.hgrm` percentile files
//! and the percentile figures of the JSON summary.

use std::fmt::Write as _;
use std::path::Path;

use hdrhistogram::Histogram;
use hdrhistogram::serialization::Deserializer;
use reach_shared::msg::TorqueSample;
use serde_json::{Value, json};

/// The metrics, in this order; the names are those of `reach-plant --hist-dir` (NAME.hdr) and of
/// the files written here (NAME.hgrm).
pub const NAMES: [&str; 8] = [
    "wake_lateness",
    "period_jitter",
    "round_trip",
    "uplink",
    "downlink",
    "infer",
    "ebp",
    "compute",
];

/// What each metric is (for the JSON and the docs).
pub const MEANING: [&str; 8] = [
    "plant wake-up minus its absolute schedule T_k = T_0 + k/rate",
    "|interval between consecutive plant wake-ups - period|",
    "state published -> torque received, seen by the plant",
    "state published -> received by the controller (controller's stamp)",
    "torque sent by the controller -> received by the plant",
    "controller inference (Controller::compute), per sample",
    "controller EBP update (Controller::adapt) after the previous sample, adapting samples only",
    "controller compute per period: inference + EBP (infer_ns + ebp_prev_ns)",
];

/// One histogram per metric, values in ns.
pub struct Metrics {
    pub h: Vec<Histogram<u64>>,
    period_ns: u64,
    last_wake: u64,
}

fn new_hist() -> Histogram<u64> {
    // 1 ns .. 100 s, 3 significant digits (what reach-plant uses); values above saturate.
    let mut h = Histogram::new_with_bounds(1, 100_000_000_000, 3).expect("valid bounds");
    // Writes every count: the pages are touched before the measurement loop.
    h.reset();
    h
}

impl Metrics {
    pub fn new(period_ns: u64) -> Self {
        Metrics {
            h: NAMES.iter().map(|_| new_hist()).collect(),
            period_ns,
            last_wake: 0,
        }
    }

    /// Reads `dir/NAME.hdr` (written by `reach-plant --hist-dir`).
    pub fn load(dir: &Path, period_ns: u64) -> Result<Self, String> {
        let mut m = Metrics::new(period_ns);
        for (name, h) in NAMES.iter().zip(m.h.iter_mut()) {
            let p = dir.join(format!("{name}.hdr"));
            let bytes =
                std::fs::read(&p).map_err(|e| format!("cannot read {}: {e}", p.display()))?;
            *h = Deserializer::new()
                .deserialize(&mut bytes.as_slice())
                .map_err(|e| format!("cannot decode {}: {e:?}", p.display()))?;
        }
        Ok(m)
    }

    pub fn get(&self, name: &str) -> &Histogram<u64> {
        let i = NAMES.iter().position(|n| *n == name).expect("known metric");
        &self.h[i]
    }

    /// The period started at `woke` for the schedule `tk`. Allocation-free.
    #[inline]
    pub fn wake(&mut self, tk: u64, woke: u64) {
        self.h[0].saturating_record(woke.saturating_sub(tk));
        if self.last_wake > 0 {
            let dt = woke.saturating_sub(self.last_wake);
            self.h[1].saturating_record(dt.abs_diff(self.period_ns));
        }
        self.last_wake = woke;
    }

    /// Torque `t` for the state published at `send_ns` arrived at `now`. Allocation-free.
    #[inline]
    pub fn answered(&mut self, send_ns: u64, now: u64, t: &TorqueSample) {
        self.h[2].saturating_record(now.saturating_sub(send_ns));
        self.h[3].saturating_record(t.recv_ns.saturating_sub(send_ns));
        self.h[4].saturating_record(now.saturating_sub(t.send_ns));
        self.h[5].saturating_record(t.infer_ns as u64);
        if t.ebp_prev_ns > 0 {
            self.h[6].saturating_record(t.ebp_prev_ns as u64);
        }
        self.h[7].saturating_record(t.infer_ns as u64 + t.ebp_prev_ns as u64);
    }

    /// Writes `dir/NAME.hgrm` for every metric.
    pub fn write_hgrm(&self, dir: &Path) -> Result<(), String> {
        for (name, h) in NAMES.iter().zip(&self.h) {
            let p = dir.join(format!("{name}.hgrm"));
            std::fs::write(&p, hgrm(h))
                .map_err(|e| format!("cannot write {}: {e}", p.display()))?;
        }
        Ok(())
    }

    /// `{"round_trip": {...percentiles...}, ...}`.
    pub fn json(&self) -> Value {
        let mut m = serde_json::Map::new();
        for (name, h) in NAMES.iter().zip(&self.h) {
            m.insert(name.to_string(), percentiles(h));
        }
        Value::Object(m)
    }
}

/// Value at quantile `q`, µs (0 for an empty histogram).
pub fn q_us(h: &Histogram<u64>, q: f64) -> f64 {
    if h.is_empty() {
        0.0
    } else {
        h.value_at_quantile(q) as f64 / 1e3
    }
}

/// p50 … p99.99, max, mean, count, µs.
pub fn percentiles(h: &Histogram<u64>) -> Value {
    let r = |v: f64| (v * 1000.0).round() / 1000.0;
    json!({
        "count": h.len(),
        "p50_us": r(q_us(h, 0.5)),
        "p90_us": r(q_us(h, 0.9)),
        "p99_us": r(q_us(h, 0.99)),
        "p999_us": r(q_us(h, 0.999)),
        "p9999_us": r(q_us(h, 0.9999)),
        "max_us": r(if h.is_empty() { 0.0 } else { h.max() as f64 / 1e3 }),
        "mean_us": r(if h.is_empty() { 0.0 } else { h.mean() / 1e3 }),
    })
}

/// The HdrHistogram percentile-distribution text (`outputPercentileDistribution`, values in µs,
/// 5 ticks per half distance), as read by the HdrHistogram plotter.
pub fn hgrm(h: &Histogram<u64>) -> String {
    let mut s = String::new();
    let _ = write!(
        s,
        "{:>12} {:>14} {:>10} {:>14}\n\n",
        "Value", "Percentile", "TotalCount", "1/(1-Percentile)"
    );
    if !h.is_empty() {
        let mut total = 0u64;
        for v in h.iter_quantiles(5) {
            total += v.count_since_last_iteration();
            let q = v.quantile_iterated_to();
            let us = h.highest_equivalent(v.value_iterated_to()) as f64 / 1e3;
            if q < 1.0 {
                let _ = writeln!(s, "{us:12.3} {q:2.12} {total:10} {:14.2}", 1.0 / (1.0 - q));
            } else {
                let _ = writeln!(s, "{us:12.3} {q:2.12} {total:10}");
            }
        }
    }
    let (mean, sd, max) = if h.is_empty() {
        (0.0, 0.0, 0.0)
    } else {
        (h.mean() / 1e3, h.stdev() / 1e3, h.max() as f64 / 1e3)
    };
    let _ = writeln!(s, "#[Mean    = {mean:12.3}, StdDeviation   = {sd:12.3}]");
    let _ = writeln!(
        s,
        "#[Max     = {max:12.3}, Total count    = {:12}]",
        h.len()
    );
    let _ = writeln!(
        s,
        "#[Buckets = {:12}, SubBuckets     = {:12}]",
        h.buckets(),
        h.distinct_values()
    );
    s
}

/// (1/(1−q), µs) points of the percentile curve, for the plot.
pub fn curve(h: &Histogram<u64>) -> Vec<(f64, f64)> {
    if h.is_empty() {
        return Vec::new();
    }
    h.iter_quantiles(5)
        .filter(|v| v.quantile_iterated_to() < 1.0)
        .map(|v| {
            (
                1.0 / (1.0 - v.quantile_iterated_to()),
                (h.highest_equivalent(v.value_iterated_to()) as f64 / 1e3).max(0.01),
            )
        })
        .collect()
}
