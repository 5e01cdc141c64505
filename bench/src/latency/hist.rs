//! The per-sample histograms of one transport (HdrHistogram, ns), their `.hgrm` percentile files
//! and the percentile figures of the JSON summary.

use std::fmt::Write as _;
use std::path::Path;

use hdrhistogram::Histogram;
use serde_json::{Value, json};

pub use reach_ipc::loop_hist::{LoopHistograms as Metrics, NAMES};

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

/// Writes `dir/NAME.hgrm` (HdrHistogram percentile text) for every metric.
pub fn write_hgrm(m: &Metrics, dir: &Path) -> Result<(), String> {
    for (name, h) in NAMES.iter().zip(&m.h) {
        let p = dir.join(format!("{name}.hgrm"));
        std::fs::write(&p, hgrm(h)).map_err(|e| format!("cannot write {}: {e}", p.display()))?;
    }
    Ok(())
}

/// `{"round_trip": {...percentiles...}, ...}`.
pub fn json(m: &Metrics) -> Value {
    let mut o = serde_json::Map::new();
    for (name, h) in NAMES.iter().zip(&m.h) {
        o.insert(name.to_string(), percentiles(h));
    }
    Value::Object(o)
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
