//! Training data (SPEC §3): the teacher on the nominal arm, moving from target to target.
//!
//! Generation is split into a fixed number of chains, each with its own ChaCha8 stream of the
//! seed; chains run in parallel (rayon) and are concatenated in chain order, so the output for a
//! seed is the same whatever the thread count.

use std::io::{BufRead, BufWriter, Read, Write};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

use indicatif::{ProgressBar, ProgressStyle};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::Distribution;
use rayon::prelude::*;
use reach_shared::arm::{self, Arm, Geometry, JointState, workspace};
use reach_shared::glam::DVec3;
use reach_shared::rbf::{DIM, OUT};
use reach_shared::teacher::{self, DAMPING_MAX, DAMPING_MIN};

/// CSV header of a data file.
pub const HEADER: &str = "q1,q2,q3,qd1,qd2,qd3,e1,e2,e3,damping,tau1,tau2,tau3";
/// Magic of the binary data format: "REACHDAT", u32 version, u32 columns, u64 rows, then rows of
/// 13 little-endian f64.
const MAGIC: &[u8; 8] = b"REACHDAT";
const COLS: usize = DIM + OUT;

/// ‖q̇‖ (rad/s) and ‖r − r_d‖ (m) of an input row `x` = [q, q̇, r − r_d, C].
pub fn speed_and_error(x: &[f64]) -> (f64, f64) {
    let n = |a: &[f64]| a.iter().map(|v| v * v).sum::<f64>().sqrt();
    (n(&x[3..6]), n(&x[6..9]))
}

/// Input/output pairs, row-major.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Dataset {
    /// n × 10: q, q̇, r − r_d, C.
    pub x: Vec<f64>,
    /// n × 3: τ (clipped).
    pub y: Vec<f64>,
}

impl Dataset {
    pub fn len(&self) -> usize {
        self.y.len() / OUT
    }

    pub fn is_empty(&self) -> bool {
        self.y.is_empty()
    }

    pub fn push(&mut self, x: &[f64; DIM], y: &[f64; OUT]) {
        self.x.extend_from_slice(x);
        self.y.extend_from_slice(y);
    }

    pub fn row(&self, i: usize) -> ([f64; DIM], [f64; OUT]) {
        (
            self.x[i * DIM..(i + 1) * DIM].try_into().unwrap(),
            self.y[i * OUT..(i + 1) * OUT].try_into().unwrap(),
        )
    }

    pub fn extend(&mut self, other: &Dataset) {
        self.x.extend_from_slice(&other.x);
        self.y.extend_from_slice(&other.y);
    }

    /// The rows at `idx`, in that order.
    pub fn select(&self, idx: &[usize]) -> Dataset {
        let mut d = Dataset::default();
        for &i in idx {
            let (x, y) = self.row(i);
            d.push(&x, &y);
        }
        d
    }

    /// Writes CSV (`.csv`) or the binary format (any other extension), atomically.
    pub fn save(&self, path: &Path) -> std::io::Result<()> {
        let tmp = path.with_extension("tmp");
        {
            let mut w = BufWriter::with_capacity(1 << 20, std::fs::File::create(&tmp)?);
            if path.extension().is_some_and(|e| e == "csv") {
                writeln!(w, "{HEADER}")?;
                let mut buf = ryu::Buffer::new();
                let mut line = String::with_capacity(400);
                for i in 0..self.len() {
                    line.clear();
                    let (x, y) = self.row(i);
                    for (j, v) in x.iter().chain(&y).enumerate() {
                        if j > 0 {
                            line.push(',');
                        }
                        line.push_str(buf.format(*v));
                    }
                    line.push('\n');
                    w.write_all(line.as_bytes())?;
                }
            } else {
                w.write_all(MAGIC)?;
                w.write_all(&1u32.to_le_bytes())?;
                w.write_all(&(COLS as u32).to_le_bytes())?;
                w.write_all(&(self.len() as u64).to_le_bytes())?;
                for i in 0..self.len() {
                    let (x, y) = self.row(i);
                    for v in x.iter().chain(&y) {
                        w.write_all(&v.to_le_bytes())?;
                    }
                }
            }
            w.flush()?;
        }
        std::fs::rename(&tmp, path)
    }

    /// Reads either format (told apart by the magic bytes).
    pub fn load(path: &Path) -> Result<Dataset, String> {
        let p = path.display();
        let mut f = std::fs::File::open(path).map_err(|e| format!("cannot read {p}: {e}"))?;
        let mut head = [0u8; 8];
        let n = f.read(&mut head).map_err(|e| format!("{p}: {e}"))?;
        drop(f);
        if n == 8 && &head == MAGIC {
            let bytes = std::fs::read(path).map_err(|e| format!("{p}: {e}"))?;
            if bytes.len() < 24 {
                return Err(format!("{p}: truncated header"));
            }
            let cols = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
            let rows = u64::from_le_bytes(bytes[16..24].try_into().unwrap()) as usize;
            if cols != COLS {
                return Err(format!("{p}: {cols} columns, expected {COLS}"));
            }
            if bytes.len() != 24 + rows * cols * 8 {
                return Err(format!(
                    "{p}: {} bytes, expected {} for {rows} rows (truncated?)",
                    bytes.len(),
                    24 + rows * cols * 8
                ));
            }
            let mut d = Dataset::default();
            for r in bytes[24..].chunks_exact(COLS * 8) {
                let v: Vec<f64> = r
                    .chunks_exact(8)
                    .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
                    .collect();
                d.x.extend_from_slice(&v[..DIM]);
                d.y.extend_from_slice(&v[DIM..]);
            }
            d.check(&p.to_string())?;
            return Ok(d);
        }
        let f = std::fs::File::open(path).map_err(|e| format!("{p}: {e}"))?;
        let mut lines = std::io::BufReader::with_capacity(1 << 20, f).lines();
        match lines.next() {
            Some(Ok(h)) if h.trim_end() == HEADER => {}
            _ => return Err(format!("{p}: the first line is not the header {HEADER}")),
        }
        let mut d = Dataset::default();
        for (i, l) in lines.enumerate() {
            let l = l.map_err(|e| format!("{p}: {e}"))?;
            if l.is_empty() {
                continue;
            }
            let mut k = 0;
            for tok in l.split(',') {
                let v: f64 = tok.trim().parse().map_err(|_| {
                    format!(
                        "{p} line {}: field {} ({tok:?}) is not a number",
                        i + 2,
                        k + 1
                    )
                })?;
                if k < DIM {
                    d.x.push(v)
                } else if k < COLS {
                    d.y.push(v)
                }
                k += 1;
            }
            if k != COLS {
                return Err(format!("{p} line {}: {k} fields, expected {COLS}", i + 2));
            }
        }
        d.check(&p.to_string())?;
        Ok(d)
    }

    fn check(&self, name: &str) -> Result<(), String> {
        if let Some(i) = self.x.iter().chain(&self.y).position(|v| !v.is_finite()) {
            return Err(format!("{name}: NaN or Inf at value {i}"));
        }
        if self.is_empty() {
            return Err(format!("{name}: no samples"));
        }
        Ok(())
    }
}

/// How the generator records samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GenConfig {
    pub samples: usize,
    pub seed: u64,
    /// Record one sample in `stride` (1 = every control sample, the paper's procedure), at a
    /// random phase per move.
    pub stride: usize,
    pub rate_hz: f64,
    /// A move ends when the tip is within this distance of the target and slower than
    /// `still_speed` (the paper's "sufficiently small distance"), or after `max_move_s`.
    pub still_dist: f64,
    pub still_speed: f64,
    pub max_move_s: f64,
    /// Probability that a move starts at rest at a fresh random point rather than at the end of
    /// the previous move.
    pub fresh_start: f64,
    /// Standard deviation (Nm) of a slowly varying torque disturbance applied during generation
    /// (an Ornstein–Uhlenbeck process with a 0.1 s time constant). The recorded label stays the
    /// teacher's torque at the visited state, so the data show how to correct deviations from
    /// the ideal path (DART-style noise injection). 0 = the paper's procedure.
    pub perturb: f64,
    pub progress: bool,
}

impl Default for GenConfig {
    fn default() -> Self {
        GenConfig {
            samples: 1_000_000,
            seed: 1,
            stride: 1,
            rate_hz: 1000.0,
            still_dist: 1e-3,
            still_speed: 1e-3,
            max_move_s: 12.0,
            fresh_start: 0.0,
            perturb: 0.0,
            progress: false,
        }
    }
}

/// Number of independent chains (fixed, so the output does not depend on the thread count).
pub const CHAINS: usize = 64;

/// Draws a move's target and damping.
pub fn random_move(rng: &mut ChaCha8Rng) -> (DVec3, f64) {
    let target = workspace::sample(|| rng.random::<f64>());
    let c = DAMPING_MIN + (DAMPING_MAX - DAMPING_MIN) * rng.random::<f64>();
    (target, c)
}

/// Rest state at a random workspace point.
pub fn random_rest(rng: &mut ChaCha8Rng) -> JointState {
    let p = workspace::sample(|| rng.random::<f64>());
    JointState {
        q: arm::inverse_kinematics(p).expect("workspace points are reachable"),
        qd: [0.0; 3],
    }
}

/// The network input for a state, target and damping (q wrapped as in
/// [`reach_shared::control::network_input`]; the generated angles are always in range).
pub fn input(s: &JointState, target: DVec3, c: f64) -> [f64; DIM] {
    let e = Geometry::new(&s.q).tip - target;
    reach_shared::control::input_vector(&s.q, &s.qd, e.to_array(), c)
}

fn chain(
    cfg: &GenConfig,
    index: usize,
    quota: usize,
    done: &AtomicU64,
    bar: &ProgressBar,
) -> Dataset {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    rng.set_stream(index as u64);
    let dt = 1.0 / cfg.rate_hz;
    let arm = Arm::NOMINAL;
    let mut d = Dataset::default();
    d.x.reserve(quota * DIM);
    d.y.reserve(quota * OUT);
    let mut s = random_rest(&mut rng);
    let max_steps = (cfg.max_move_s * cfg.rate_hz) as usize;
    let mut since_tick = 0u64;
    while d.len() < quota {
        if rng.random::<f64>() < cfg.fresh_start {
            s = random_rest(&mut rng);
        }
        let (target, c) = random_move(&mut rng);
        let phase = rng.random_range(0..cfg.stride);
        // OU disturbance: dw = −w/τc dt + σ √(2/τc) dW.
        let tc = 0.1;
        let mut w = [0.0f64; 3];
        let ou_a = (-dt / tc).exp();
        let ou_b = cfg.perturb * (1.0 - ou_a * ou_a).sqrt();
        for k in 0..max_steps {
            let g = Geometry::new(&s.q);
            let speed = (g.j * DVec3::from_array(s.qd)).length();
            if (g.tip - target).length() < cfg.still_dist && speed < cfg.still_speed {
                break;
            }
            let tau = teacher::torque(&arm, &s.q, &s.qd, target, c);
            if k % cfg.stride == phase && d.len() < quota {
                d.push(&input(&s, target, c), &tau);
                since_tick += 1;
            }
            if cfg.perturb > 0.0 {
                for wi in &mut w {
                    let z: f64 = rand_distr::StandardNormal.sample(&mut rng);
                    *wi = ou_a * *wi + ou_b * z;
                }
                let applied = teacher::clip([tau[0] + w[0], tau[1] + w[1], tau[2] + w[2]]);
                s = arm.rk4_step(&s, applied, dt);
            } else {
                s = arm.rk4_step(&s, tau, dt);
            }
        }
        if since_tick >= 4096 {
            let n = done.fetch_add(since_tick, Ordering::Relaxed) + since_tick;
            bar.set_position(n);
            since_tick = 0;
        }
    }
    done.fetch_add(since_tick, Ordering::Relaxed);
    d
}

/// Generates `cfg.samples` pairs.
pub fn generate(cfg: &GenConfig) -> Dataset {
    let bar = if cfg.progress {
        let b = ProgressBar::new(cfg.samples as u64);
        b.set_style(
            ProgressStyle::with_template("{bar:40} {pos}/{len} samples ({per_sec}, eta {eta})")
                .expect("template"),
        );
        b
    } else {
        ProgressBar::hidden()
    };
    let done = AtomicU64::new(0);
    let base = cfg.samples / CHAINS;
    let extra = cfg.samples % CHAINS;
    let parts: Vec<Dataset> = (0..CHAINS)
        .into_par_iter()
        .map(|i| chain(cfg, i, base + usize::from(i < extra), &done, &bar))
        .collect();
    bar.finish_and_clear();
    let mut out = Dataset::default();
    out.x.reserve(cfg.samples * DIM);
    out.y.reserve(cfg.samples * OUT);
    for p in &parts {
        out.extend(p);
    }
    out
}
