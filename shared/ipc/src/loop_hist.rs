//! The per-sample loop histograms (HdrHistogram, ns): recorded by `reach-plant --hist-dir DIR`
//! and by `reach-bench latency`'s own baselines, read back by the bench — one definition for both.
//!
//! Allocated and pre-touched before the loop; recording into a pre-sized
//! `hdrhistogram::Histogram` is an index computation and an increment (no allocation, no I/O).
//! At exit each histogram is written to `DIR/NAME.hdr` in the HdrHistogram V2 serialisation.

use std::path::Path;

use hdrhistogram::Histogram;
use hdrhistogram::serialization::{Deserializer, Serializer, V2Serializer};
use reach_shared::msg::TorqueSample;

/// The histograms, ns: file names in this order.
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

/// One histogram per metric of [`NAMES`], values in ns.
pub struct LoopHistograms {
    pub h: Vec<Histogram<u64>>,
    period_ns: u64,
    last_wake: u64,
}

impl LoopHistograms {
    pub fn new(period_ns: u64) -> Self {
        let h = NAMES
            .iter()
            .map(|_| {
                // 1 ns .. 100 s, 3 significant digits; values above saturate.
                let mut h = Histogram::new_with_bounds(1, 100_000_000_000, 3).expect("valid");
                // reset() writes every count, so the pages are touched before the loop.
                h.reset();
                h
            })
            .collect();
        LoopHistograms {
            h,
            period_ns,
            last_wake: 0,
        }
    }

    /// The period started at `woke` for the schedule `tk`: lateness, and |interval − P|.
    #[inline]
    pub fn wake(&mut self, tk: u64, woke: u64) {
        self.h[0].saturating_record(woke.saturating_sub(tk));
        if self.last_wake > 0 {
            let dt = woke.saturating_sub(self.last_wake);
            self.h[1].saturating_record(dt.abs_diff(self.period_ns));
        }
        self.last_wake = woke;
    }

    /// Torque `t` for the state published at `send_ns` was received at `now`.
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

    /// Reads `dir/NAME.hdr` (as written by [`LoopHistograms::write`]).
    pub fn load(dir: &Path, period_ns: u64) -> Result<Self, String> {
        let mut m = LoopHistograms::new(period_ns);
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

    /// The histogram of metric `name` (one of [`NAMES`]).
    pub fn get(&self, name: &str) -> &Histogram<u64> {
        let i = NAMES.iter().position(|n| *n == name).expect("known metric");
        &self.h[i]
    }

    /// Writes `dir/NAME.hdr` for every histogram.
    pub fn write(&self, dir: &Path) -> Result<(), String> {
        std::fs::create_dir_all(dir)
            .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
        for (name, h) in NAMES.iter().zip(&self.h) {
            let mut buf = Vec::new();
            V2Serializer::new()
                .serialize(h, &mut buf)
                .map_err(|e| format!("cannot serialise histogram {name}: {e:?}"))?;
            let p = dir.join(format!("{name}.hdr"));
            std::fs::write(&p, buf).map_err(|e| format!("cannot write {}: {e}", p.display()))?;
        }
        Ok(())
    }
}
