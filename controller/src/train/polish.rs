//! Least-squares polish of a fitted network's output weights near rest (docs/learning.md).
//!
//! Why: the frozen network's final error is set by its torque error at rest on the target (the
//! gravity torque; about 1 mm per 0.1–0.15 Nm), and the ε-SVR's box constraint C keeps that
//! static fit 1.3–2× outside its tube (docs/learning.md). The polish keeps the SVR's centers
//! and γ (the SPEC §7 network is unchanged in form) and moves only the output weights, by
//! weighted ridge least squares:
//!
//! ```text
//! min_Δ  Σ_rest ‖φ_j Δ − (τ_j − f(x_j))‖²  +  a Σ_anchor ‖φ_j Δ‖²  +  μ ‖Δ‖²
//! ```
//!
//! on z-scored outputs: "rest" rows are teacher-labelled states at and near rest on a target
//! (tip error within `radius`, tip speed within `speed`), "anchor" rows are teacher states of
//! whole moves away from the target, where the fitted function is kept as it is. The weights
//! change as EBP would change them on-line, but once, on the states that set the end accuracy.
//!
//! The solve is preconditioned conjugate gradients (Jacobi) on the normal equations over the
//! stored feature matrix Φ (rows × N, f64), a fixed number of iterations. Written by hand:
//! forming and factorising the N × N Gram matrix (N ≈ 10k) with nalgebra costs more than 100
//! CG iterations, and CG needs only the two products with Φ. Every reduction runs in a fixed
//! order (rows or column blocks split over rayon, each summed sequentially), so the result is
//! the same for a seed whatever the thread count.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::Distribution;
use rayon::prelude::*;
use reach_shared::arm::{self, Arm, Geometry, JointState, workspace};
use reach_shared::glam::DVec3;
use reach_shared::model::Model;
use reach_shared::rbf::{DIM, OUT, RbfParams, exp_neg};
use reach_shared::teacher::{self, DAMPING_MAX, DAMPING_MIN};

use super::data::{self, Dataset, GenConfig};

/// Settings of a polish.
#[derive(Debug, Clone, PartialEq)]
pub struct PolishConfig {
    /// Teacher-labelled rows at and near rest on a target.
    pub rest: usize,
    /// Rows of whole moves (teacher) where the fitted function is kept.
    pub anchors: usize,
    /// Weight of an anchor row against a rest row.
    pub anchor_weight: f64,
    /// Ridge μ relative to the mean diagonal of ΦᵀWΦ.
    pub lambda: f64,
    /// Conjugate-gradient iterations.
    pub iterations: usize,
    /// Largest tip error of a rest row, m.
    pub radius: f64,
    /// Largest tip speed of a rest row, m/s.
    pub speed: f64,
    pub seed: u64,
}

impl Default for PolishConfig {
    fn default() -> Self {
        PolishConfig {
            rest: 6000,
            anchors: 12_000,
            anchor_weight: 1.0,
            lambda: 1e-6,
            iterations: 200,
            radius: 0.01,
            speed: 0.02,
            seed: 1,
        }
    }
}

/// What a polish did, measured on its own rows (Nm RMS per joint).
#[derive(Debug, Clone, Copy)]
pub struct PolishReport {
    pub rest_rows: usize,
    pub anchor_rows: usize,
    pub rest_before: [f64; OUT],
    pub rest_after: [f64; OUT],
    /// RMS change of the prediction on the anchor rows.
    pub anchor_change: [f64; OUT],
    /// ‖r_k‖ / ‖r_0‖ of the normal equations after the last iteration, per joint.
    pub residual: [f64; OUT],
    /// RMS of the weight change against the RMS of the weights, per joint.
    pub weight_change: [f64; OUT],
    pub seconds: f64,
}

/// Chains of rest rows (fixed, so the rows do not depend on the thread count).
const CHAINS: usize = 64;

/// A uniform point in the ball of radius `r`.
fn in_ball(rng: &mut ChaCha8Rng, r: f64) -> DVec3 {
    let n = rand_distr::StandardNormal;
    let v = DVec3::new(n.sample(rng), n.sample(rng), n.sample(rng));
    let len = v.length();
    if len == 0.0 {
        return DVec3::ZERO;
    }
    v / len * (r * rng.random::<f64>().cbrt())
}

/// Teacher-labelled states at and near rest on a target: the tip anywhere in the workspace;
/// seven in ten exactly on the target at rest (the static torque that sets the final error),
/// the others on the last approach: the tip within `radius` of the target, moving towards it
/// at up to `speed` (the speed grows with the distance, as at the end of a move; joint speeds
/// above 2 rad/s, near singular poses, are dropped to rest); the damping uniform in [450, 850].
pub fn rest_rows(n: usize, radius: f64, speed: f64, seed: u64) -> Dataset {
    let parts: Vec<Dataset> = (0..CHAINS)
        .into_par_iter()
        .map(|c| {
            let quota = n / CHAINS + usize::from(c < n % CHAINS);
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            rng.set_stream(c as u64);
            let mut d = Dataset::default();
            while d.len() < quota {
                let p = workspace::sample(|| rng.random::<f64>());
                let q = arm::inverse_kinematics(p).expect("workspace points are reachable");
                let g = Geometry::new(&q);
                let mut qd = [0.0; 3];
                let mut e = DVec3::ZERO;
                if rng.random::<f64>() < 0.3 {
                    e = in_ball(&mut rng, radius);
                    // Towards the target, at up to `speed` when `radius` away, a little off line.
                    let v = -e / radius.max(1e-9) * (speed * rng.random::<f64>())
                        + in_ball(&mut rng, 0.1 * speed);
                    if g.j.determinant().abs() > 1e-6 {
                        let w = g.j.inverse() * v;
                        if w.abs().max_element() < 2.0 {
                            qd = w.to_array();
                        }
                    }
                }
                let target = g.tip - e;
                let c = DAMPING_MIN + (DAMPING_MAX - DAMPING_MIN) * rng.random::<f64>();
                let tau = teacher::torque(&Arm::NOMINAL, &q, &qd, target, c);
                d.push(&data::input(&JointState { q, qd }, target, c), &tau);
            }
            d
        })
        .collect();
    let mut out = Dataset::default();
    for p in &parts {
        out.extend(p);
    }
    out
}

/// Teacher states of whole moves (stride 25, a fifth of the moves from a fresh rest start)
/// farther than `2 · radius` from their target or faster than 0.5 rad/s.
pub fn anchor_rows(n: usize, radius: f64, seed: u64) -> Dataset {
    if n == 0 {
        return Dataset::default();
    }
    let d = data::generate(&GenConfig {
        samples: 3 * n,
        seed: seed.wrapping_add(7000),
        stride: 25,
        fresh_start: 0.2,
        ..GenConfig::default()
    });
    let keep: Vec<usize> = (0..d.len())
        .filter(|&i| {
            let (s, e) = data::speed_and_error(&d.row(i).0);
            e > 2.0 * radius || s > 0.5
        })
        .take(n)
        .collect();
    d.select(&keep)
}

/// Φ (rows × N, row-major) of the network's centers at the rows' normalised inputs.
fn features(p: &RbfParams, xn: &[[f64; DIM]]) -> Vec<f64> {
    let n = p.weights.len() / OUT;
    let mut phi = vec![0.0; xn.len() * n];
    phi.par_chunks_mut(n).zip(xn).for_each(|(row, x)| {
        for (i, v) in row.iter_mut().enumerate() {
            let c = &p.centers[i * DIM..(i + 1) * DIM];
            let r2: f64 = c.iter().zip(x).map(|(a, b)| (a - b) * (a - b)).sum();
            *v = exp_neg(-p.gamma * r2);
        }
    });
    phi
}

/// u = Φ v for three vectors (`v[o]` of length N); one row per task, so deterministic.
fn mul(phi: &[f64], n: usize, v: &[Vec<f64>; OUT]) -> Vec<[f64; OUT]> {
    phi.par_chunks(n)
        .map(|row| {
            let mut acc = [0.0; OUT];
            for (o, a) in acc.iter_mut().enumerate() {
                *a = row.iter().zip(&v[o]).map(|(x, y)| x * y).sum();
            }
            acc
        })
        .collect()
}

/// g = Φᵀ s for three vectors (`s[j]` per row), over column blocks, each summed over the rows in
/// order: deterministic.
fn mul_t(phi: &[f64], n: usize, s: &[[f64; OUT]]) -> [Vec<f64>; OUT] {
    const BLOCK: usize = 256;
    let blocks: Vec<(usize, [Vec<f64>; OUT])> = (0..n.div_ceil(BLOCK))
        .into_par_iter()
        .map(|b| {
            let lo = b * BLOCK;
            let hi = (lo + BLOCK).min(n);
            let mut acc: [Vec<f64>; OUT] = core::array::from_fn(|_| vec![0.0; hi - lo]);
            for (j, sj) in s.iter().enumerate() {
                let row = &phi[j * n + lo..j * n + hi];
                for (o, a) in acc.iter_mut().enumerate() {
                    let k = sj[o];
                    if k != 0.0 {
                        for (ai, x) in a.iter_mut().zip(row) {
                            *ai += k * x;
                        }
                    }
                }
            }
            (lo, acc)
        })
        .collect();
    let mut g: [Vec<f64>; OUT] = core::array::from_fn(|_| vec![0.0; n]);
    for (lo, acc) in blocks {
        for o in 0..OUT {
            g[o][lo..lo + acc[o].len()].copy_from_slice(&acc[o]);
        }
    }
    g
}

/// diag(ΦᵀWΦ): Σ_j w_j Φ_ji², over column blocks, each summed over the rows in order.
fn weighted_square_sums(phi: &[f64], n: usize, w: &[f64]) -> Vec<f64> {
    const BLOCK: usize = 256;
    let blocks: Vec<Vec<f64>> = (0..n.div_ceil(BLOCK))
        .into_par_iter()
        .map(|b| {
            let lo = b * BLOCK;
            let hi = (lo + BLOCK).min(n);
            let mut acc = vec![0.0; hi - lo];
            for (j, &wj) in w.iter().enumerate() {
                for (a, x) in acc.iter_mut().zip(&phi[j * n + lo..j * n + hi]) {
                    *a += wj * x * x;
                }
            }
            acc
        })
        .collect();
    blocks.concat()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn rms(v: impl Iterator<Item = f64>) -> f64 {
    let (s, k) = v.fold((0.0, 0usize), |(s, k), x| (s + x * x, k + 1));
    if k == 0 { 0.0 } else { (s / k as f64).sqrt() }
}

/// Polishes `model`'s output weights (see the module docs); the centers, γ, bias and
/// normalisation stay. Returns the new model (metadata `polish_*` added) and a report.
pub fn polish(model: &Model, cfg: &PolishConfig) -> (Model, PolishReport) {
    let t = std::time::Instant::now();
    let p = &model.params;
    let n = p.weights.len() / OUT;
    let mut net = model.network();
    let rest = rest_rows(cfg.rest, cfg.radius, cfg.speed, cfg.seed);
    let anchors = anchor_rows(cfg.anchors, cfg.radius, cfg.seed);
    let m = rest.len() + anchors.len();
    let mut xn = Vec::with_capacity(m);
    // Targets (normalised residuals; 0 on anchors) and row weights.
    let mut target = Vec::with_capacity(m);
    let mut wrow = Vec::with_capacity(m);
    for (set, w, fitted) in [(&rest, 1.0, true), (&anchors, cfg.anchor_weight, false)] {
        for j in 0..set.len() {
            let (x, y) = set.row(j);
            let z = net.normalise_input(&x);
            let f = net.forward_normalised(&z);
            let yn = net.normalise_output(&y);
            xn.push(z);
            target.push(if fitted {
                core::array::from_fn(|o| yn[o] - f[o])
            } else {
                [0.0; OUT]
            });
            wrow.push(w);
        }
    }
    let phi = features(p, &xn);
    // Jacobi preconditioner: diag(ΦᵀWΦ) + μ.
    let diag = weighted_square_sums(&phi, n, &wrow);
    let mu = cfg.lambda * diag.iter().sum::<f64>() / n as f64;
    let prec: Vec<f64> = diag.iter().map(|d| 1.0 / (d + mu)).collect();
    let apply = |v: &[Vec<f64>; OUT]| -> [Vec<f64>; OUT] {
        let u = mul(&phi, n, v);
        let s: Vec<[f64; OUT]> = u
            .iter()
            .zip(&wrow)
            .map(|(u, &w)| u.map(|x| x * w))
            .collect();
        let mut g = mul_t(&phi, n, &s);
        for o in 0..OUT {
            for (gi, vi) in g[o].iter_mut().zip(&v[o]) {
                *gi += mu * vi;
            }
        }
        g
    };
    // PCG, three right-hand sides side by side.
    let wt: Vec<[f64; OUT]> = target
        .iter()
        .zip(&wrow)
        .map(|(t, &w)| t.map(|x| x * w))
        .collect();
    let mut r = mul_t(&phi, n, &wt);
    let r0: [f64; OUT] = core::array::from_fn(|o| dot(&r[o], &r[o]).sqrt());
    let mut x: [Vec<f64>; OUT] = core::array::from_fn(|_| vec![0.0; n]);
    let mut z: [Vec<f64>; OUT] =
        core::array::from_fn(|o| r[o].iter().zip(&prec).map(|(a, b)| a * b).collect());
    let mut d = z.clone();
    let mut rz: [f64; OUT] = core::array::from_fn(|o| dot(&r[o], &z[o]));
    for _ in 0..cfg.iterations {
        let ad = apply(&d);
        for o in 0..OUT {
            let dad = dot(&d[o], &ad[o]);
            if !(dad > 0.0) || rz[o] == 0.0 {
                continue;
            }
            let alpha = rz[o] / dad;
            for i in 0..n {
                x[o][i] += alpha * d[o][i];
                r[o][i] -= alpha * ad[o][i];
            }
            for i in 0..n {
                z[o][i] = r[o][i] * prec[i];
            }
            let rz_new = dot(&r[o], &z[o]);
            let beta = rz_new / rz[o];
            rz[o] = rz_new;
            for i in 0..n {
                d[o][i] = z[o][i] + beta * d[o][i];
            }
        }
    }
    let residual: [f64; OUT] = core::array::from_fn(|o| {
        if r0[o] > 0.0 {
            dot(&r[o], &r[o]).sqrt() / r0[o]
        } else {
            0.0
        }
    });
    // Effect on the rows, in Nm.
    let u = mul(&phi, n, &x);
    let scale = p.output_scale;
    let rest_before =
        core::array::from_fn(|o| rms((0..rest.len()).map(|j| target[j][o] * scale[o])));
    let rest_after =
        core::array::from_fn(|o| rms((0..rest.len()).map(|j| (target[j][o] - u[j][o]) * scale[o])));
    let anchor_change = core::array::from_fn(|o| rms((rest.len()..m).map(|j| u[j][o] * scale[o])));
    let mut params = p.clone();
    let mut weight_change = [0.0; OUT];
    for o in 0..OUT {
        let w_rms = rms((0..n).map(|i| p.weights[i * OUT + o]));
        let dw_rms = rms(x[o].iter().copied());
        weight_change[o] = if w_rms > 0.0 { dw_rms / w_rms } else { 0.0 };
        for i in 0..n {
            params.weights[i * OUT + o] += x[o][i];
        }
    }
    let mut metadata = model.metadata.clone();
    for (k, v) in [
        ("polish_rest", cfg.rest.to_string()),
        ("polish_anchors", cfg.anchors.to_string()),
        ("polish_anchor_weight", cfg.anchor_weight.to_string()),
        ("polish_lambda", cfg.lambda.to_string()),
        ("polish_iterations", cfg.iterations.to_string()),
        ("polish_radius_m", cfg.radius.to_string()),
        ("polish_speed_m_s", cfg.speed.to_string()),
        ("polish_seed", cfg.seed.to_string()),
    ] {
        metadata.insert(k.into(), v);
    }
    let report = PolishReport {
        rest_rows: rest.len(),
        anchor_rows: anchors.len(),
        rest_before,
        rest_after,
        anchor_change,
        residual,
        weight_change,
        seconds: t.elapsed().as_secs_f64(),
    };
    (Model { params, metadata }, report)
}
