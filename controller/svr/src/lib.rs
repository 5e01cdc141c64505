//! ε-SVR with a Gaussian kernel, solved by LIBSVM's SMO algorithm, for three
//! outputs that share one input matrix; the result is a merged RBF network.
//!
//! * [`fit_one`] trains one output; [`fit_three`] trains three outputs
//!   concurrently against **one** shared LRU cache of `f32` kernel rows (the
//!   kernel depends only on `x` and γ) and merges the support sets.
//! * [`predict`] is the reference evaluator of the merged network,
//!   `f(x) = Σ_i β_i K(x_i, x) + b` (LIBSVM's convention with `b = −ρ`).
//!
//! The solver reproduces LIBSVM's ε-SVR (`-s 3 -t 2`): second-order working
//! set selection, shrinking with the final unshrink/recheck, gradient
//! reconstruction, the same stopping rule, bias and dual objective. See
//! `docs/svr.md` for the design and the measurements against `libsvm-rs` and
//! scikit-learn.
//!
//! Results are deterministic: they do not depend on the number of threads, on
//! the order in which concurrent solvers fill the cache, nor on which SIMD
//! path (none, AVX2, AVX-512) the CPU gets.

mod cache;
mod kernel;
mod simd;
mod smo;
pub mod synth;

use std::sync::atomic::{AtomicUsize, Ordering};

pub use cache::CacheStats;

/// Training parameters (LIBSVM's `-g -c -p -e -m -h`).
#[derive(Clone, Debug, PartialEq)]
pub struct SvrParams {
    /// Kernel width: `K(a, b) = exp(−γ ‖a − b‖²)`. Must be positive.
    pub gamma: f64,
    /// Box constraint `C`. Must be positive.
    pub c: f64,
    /// Half-width ε of the insensitive tube. Must be non-negative.
    pub epsilon: f64,
    /// KKT tolerance of the stopping rule `m(α) − M(α) < tol` (LIBSVM `-e`).
    pub tol: f64,
    /// Kernel row cache in MiB (shared by all outputs of one fit).
    pub cache_mb: usize,
    /// LIBSVM's shrinking heuristic (`-h 1`).
    pub shrinking: bool,
    /// Iteration cap; the solution at the cap is returned.
    pub max_iter: usize,
}

impl Default for SvrParams {
    fn default() -> Self {
        SvrParams {
            gamma: 0.1,
            c: 100.0,
            epsilon: 0.01,
            tol: 1e-3,
            cache_mb: 1024,
            shrinking: true,
            max_iter: 10_000_000,
        }
    }
}

/// The solution of one output.
#[derive(Clone, Debug, PartialEq)]
pub struct SvrSolution {
    /// `β_i = α_i − α*_i`, one per training row (zero for non-support vectors).
    pub coef: Vec<f64>,
    /// Additive bias `b` (LIBSVM's `−ρ`).
    pub bias: f64,
    /// Dual objective as LIBSVM reports it: `½βᵀKβ − yᵀβ + ε Σ(α + α*)`.
    pub dual_objective: f64,
    /// SMO iterations.
    pub iterations: usize,
}

impl SvrSolution {
    /// Indices of the support vectors (`β_i ≠ 0`).
    pub fn support(&self) -> Vec<usize> {
        self.coef
            .iter()
            .enumerate()
            .filter(|(_, b)| **b != 0.0)
            .map(|(i, _)| i)
            .collect()
    }

    /// `Σ_i β_i K(x_i, x_row) + b` over the training inputs `x` (row-major, `d` wide).
    pub fn predict(&self, x: &[f64], d: usize, x_row: &[f64], gamma: f64) -> f64 {
        let mut s = self.bias;
        for (i, &b) in self.coef.iter().enumerate() {
            if b != 0.0 {
                s += b * gaussian(&x[i * d..(i + 1) * d], x_row, gamma);
            }
        }
        s
    }
}

/// Three outputs merged into one RBF network over the union of their support
/// vectors.
#[derive(Clone, Debug, PartialEq)]
pub struct RbfFit {
    /// Row indices into `x` of the union of the support vectors, sorted.
    pub support: Vec<usize>,
    /// `support.len() × 3`, row-major; 0 where a row is not an SV of that output.
    pub weights: Vec<f64>,
    /// Additive bias of each output.
    pub bias: [f64; 3],
    /// The three individual solutions (full-length `coef`).
    pub per_output: [SvrSolution; 3],
    /// Kernel cache counters of the shared cache.
    pub cache: CacheStats,
}

impl RbfFit {
    /// The centres `x[support]` as a row-major `support.len() × d` matrix.
    pub fn centers(&self, x: &[f64], d: usize) -> Vec<f64> {
        let mut c = Vec::with_capacity(self.support.len() * d);
        for &i in &self.support {
            c.extend_from_slice(&x[i * d..(i + 1) * d]);
        }
        c
    }
}

/// `exp(−γ ‖a − b‖²)` in `f64`.
pub fn gaussian(a: &[f64], b: &[f64], gamma: f64) -> f64 {
    let mut d2 = 0.0;
    for (p, q) in a.iter().zip(b) {
        let t = p - q;
        d2 += t * t;
    }
    (-gamma * d2).exp()
}

fn check(x: &[f64], d: usize, p: &SvrParams) -> usize {
    assert!(d > 0, "d must be positive");
    assert_eq!(x.len() % d, 0, "x.len() must be a multiple of d");
    assert!(
        p.gamma > 0.0 && p.gamma.is_finite(),
        "gamma must be positive"
    );
    assert!(p.c > 0.0 && p.c.is_finite(), "C must be positive");
    assert!(
        p.epsilon >= 0.0 && p.epsilon.is_finite(),
        "epsilon must be non-negative"
    );
    assert!(p.tol > 0.0, "tol must be positive");
    assert!(x.iter().all(|v| v.is_finite()), "x must be finite");
    x.len() / d
}

fn settings(p: &SvrParams) -> smo::Settings {
    smo::Settings {
        c: p.c,
        epsilon: p.epsilon,
        tol: p.tol,
        shrinking: p.shrinking,
        max_iter: p.max_iter,
        path: simd::Path::detect(),
        rows: smo::RowPolicy::from_env(),
    }
}

fn solution(o: smo::Outcome) -> SvrSolution {
    SvrSolution {
        coef: o.coef,
        bias: o.bias,
        dual_objective: o.obj,
        iterations: o.iterations,
    }
}

/// Trains one output. `x`: row-major `n × d`, `y`: length `n`.
///
/// # Panics
/// On inconsistent shapes, non-finite inputs or invalid parameters.
pub fn fit_one(x: &[f64], d: usize, y: &[f64], p: &SvrParams) -> SvrSolution {
    let n = check(x, d, p);
    assert_eq!(y.len(), n, "y must have one value per row of x");
    assert!(y.iter().all(|v| v.is_finite()), "y must be finite");
    let cache = cache::RowCache::new(kernel::KernelData::new(x, d, p.gamma), p.cache_mb);
    let running = AtomicUsize::new(1);
    let par = smo::Par {
        running: &running,
        threads: rayon::current_num_threads(),
    };
    solution(smo::solve(&cache, y, None, None, &settings(p), &par))
}

/// Trains three outputs sharing `x` and returns them merged as one RBF
/// network. The three SMO solvers run concurrently (one OS thread each) and
/// share one kernel row cache of `p.cache_mb` MiB, so a row computed for one
/// output serves the others.
///
/// # Panics
/// On inconsistent shapes, non-finite inputs or invalid parameters.
pub fn fit_three(x: &[f64], d: usize, y: [&[f64]; 3], p: &SvrParams) -> RbfFit {
    fit_three_impl(x, d, y, p, None, [p.epsilon; 3], None)
}

/// [`fit_three`] with its own tube half-width per output (`p.epsilon` is not used): the
/// three solvers are independent but for the shared kernel cache, so this is exactly three
/// [`fit_one`]s with `epsilon` set per output, merged. With `eps == [p.epsilon; 3]` the solution
/// is bit-identical to [`fit_three`]'s. Used to fit the outputs whose error costs more (the
/// elbow's torque at rest, docs/learning.md) more tightly.
///
/// # Panics
/// As [`fit_three`], and if an `eps` is negative or not finite.
pub fn fit_three_with_output_eps(
    x: &[f64],
    d: usize,
    y: [&[f64]; 3],
    p: &SvrParams,
    eps: [f64; 3],
) -> RbfFit {
    check_output_eps(&eps);
    fit_three_impl(x, d, y, p, None, eps, None)
}

/// [`fit_three`] with a tube half-width per row: row `i` costs nothing while its prediction
/// is within `eps_rows[i]` of its target (`p.epsilon` is not used). The dual is LIBSVM's with
/// the linear term `ε_i ∓ y_i` per point instead of one ε, so every step of the solver is
/// unchanged; with every `eps_rows[i] == p.epsilon` the solution is bit-identical to
/// [`fit_three`]'s. Used to fit some states (the end of a move) more tightly than the rest.
///
/// # Panics
/// As [`fit_three`], and if `eps_rows` is not one finite, non-negative value per row.
pub fn fit_three_with_eps(
    x: &[f64],
    d: usize,
    y: [&[f64]; 3],
    p: &SvrParams,
    eps_rows: &[f64],
) -> RbfFit {
    assert!(
        eps_rows.iter().all(|e| e.is_finite() && *e >= 0.0),
        "eps_rows must be finite and non-negative"
    );
    fit_three_impl(x, d, y, p, Some([eps_rows; 3]), [p.epsilon; 3], None)
}

/// [`fit_three`] with a tube half-width per row *and* output: row `i` of output `o` costs
/// nothing while its prediction is within `eps[o][i]` of its target (`p.epsilon` is not used).
/// Each output is [`fit_three_with_eps`]'s per-row fit with its own rows' tubes, so with
/// `eps == [e; 3]` the solution is bit-identical to `fit_three_with_eps(.., e)`. Used to narrow
/// the per-joint tubes (in Nm, [`fit_three_with_output_eps`]) only where the end accuracy is
/// decided: the states near the end of a move (docs/learning.md).
///
/// # Panics
/// As [`fit_three`], and if an `eps[o]` is not one finite, non-negative value per row.
pub fn fit_three_with_row_output_eps(
    x: &[f64],
    d: usize,
    y: [&[f64]; 3],
    p: &SvrParams,
    eps: [&[f64]; 3],
) -> RbfFit {
    assert!(
        eps.iter()
            .flat_map(|e| e.iter())
            .all(|e| e.is_finite() && *e >= 0.0),
        "the per-row epsilons must be finite and non-negative"
    );
    fit_three_impl(x, d, y, p, Some(eps), [p.epsilon; 3], None)
}

/// [`fit_three_with_output_eps`] with a box constraint per row: `β_i = α_i − α*_i` of row `i`
/// is bounded by `c_rows[i]` instead of `p.c` (LIBSVM's weighted C: the two-variable update
/// clips each variable at its own bound), on all three outputs. With every `c_rows[i] == p.c`
/// the solution is bit-identical to [`fit_three_with_output_eps`]'s. Used to let the static fit
/// at the end of a move leave the box that binds it at the recipe's C, while the transients
/// keep theirs (docs/learning.md).
///
/// # Panics
/// As [`fit_three_with_output_eps`], and if `c_rows` is not one finite value > 0 per row.
pub fn fit_three_with_row_c(
    x: &[f64],
    d: usize,
    y: [&[f64]; 3],
    p: &SvrParams,
    eps: [f64; 3],
    c_rows: &[f64],
) -> RbfFit {
    check_output_eps(&eps);
    assert!(
        c_rows.iter().all(|c| c.is_finite() && *c > 0.0),
        "c_rows must be finite and positive"
    );
    fit_three_impl(x, d, y, p, None, eps, Some(c_rows))
}

fn check_output_eps(eps: &[f64; 3]) {
    assert!(
        eps.iter().all(|e| e.is_finite() && *e >= 0.0),
        "the per-output epsilons must be finite and non-negative"
    );
}

fn fit_three_impl(
    x: &[f64],
    d: usize,
    y: [&[f64]; 3],
    p: &SvrParams,
    eps_rows: Option<[&[f64]; 3]>,
    eps_out: [f64; 3],
    c_rows: Option<&[f64]>,
) -> RbfFit {
    let n = check(x, d, p);
    if let Some(c) = c_rows {
        assert_eq!(c.len(), n, "c_rows must have one value per row of x");
    }
    for e in eps_rows.iter().flatten() {
        assert_eq!(e.len(), n, "eps_rows must have one value per row of x");
    }
    for yo in y {
        assert_eq!(yo.len(), n, "each y must have one value per row of x");
        assert!(yo.iter().all(|v| v.is_finite()), "y must be finite");
    }
    let cache = cache::RowCache::new(kernel::KernelData::new(x, d, p.gamma), p.cache_mb);
    let settings_out = eps_out.map(|e| {
        let mut s = settings(p);
        s.epsilon = e;
        s
    });
    let running = AtomicUsize::new(3);
    let par = smo::Par {
        running: &running,
        threads: rayon::current_num_threads(),
    };
    let outs: Vec<smo::Outcome> = std::thread::scope(|scope| {
        let handles: Vec<_> = y
            .iter()
            .zip(&settings_out)
            .enumerate()
            .map(|(k, (yo, s))| {
                let (cache, par, running) = (&cache, &par, &running);
                let rows = eps_rows.map(|e| e[k]);
                scope.spawn(move || {
                    let o = smo::solve(cache, yo, rows, c_rows, s, par);
                    running.fetch_sub(1, Ordering::Relaxed);
                    o
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
            .collect()
    });
    let [a, b, c]: [smo::Outcome; 3] = match outs.try_into() {
        Ok(v) => v,
        Err(_) => unreachable!("three solvers"),
    };
    let per_output = [solution(a), solution(b), solution(c)];
    let support: Vec<usize> = (0..n)
        .filter(|&i| per_output.iter().any(|s| s.coef[i] != 0.0))
        .collect();
    let mut weights = Vec::with_capacity(support.len() * 3);
    for &i in &support {
        for s in &per_output {
            weights.push(s.coef[i]);
        }
    }
    RbfFit {
        support,
        weights,
        bias: [per_output[0].bias, per_output[1].bias, per_output[2].bias],
        per_output,
        cache: cache.stats(),
    }
}

/// Reference predictor of the merged network:
/// `f_o(x) = Σ_s weights[s·3 + o] · exp(−γ ‖centers[s] − x‖²) + bias[o]`.
/// `centers` is row-major `m × d`, `weights` is `m × 3`.
pub fn predict(
    x_row: &[f64],
    centers: &[f64],
    d: usize,
    weights: &[f64],
    bias: [f64; 3],
    gamma: f64,
) -> [f64; 3] {
    assert_eq!(x_row.len(), d, "x_row must have d values");
    assert_eq!(
        centers.len() % d,
        0,
        "centers.len() must be a multiple of d"
    );
    let m = centers.len() / d;
    assert_eq!(weights.len(), 3 * m, "weights must be m × 3");
    let mut out = bias;
    for (c, w) in centers.chunks_exact(d).zip(weights.chunks_exact(3)) {
        let k = gaussian(c, x_row, gamma);
        out[0] += w[0] * k;
        out[1] += w[1] * k;
        out[2] += w[2] * k;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_row_policy_gives_the_same_solution() {
        let ds = synth::arm_like(900, 10, 2, 0.01);
        let p = SvrParams::default();
        let cache = cache::RowCache::new(kernel::KernelData::new(&ds.x, ds.d, p.gamma), 1);
        let running = AtomicUsize::new(1);
        let par = smo::Par {
            running: &running,
            threads: 1,
        };
        let policies = [
            smo::RowPolicy::Cache,
            smo::RowPolicy::Compute,
            smo::RowPolicy::Hybrid,
        ];
        let outs: Vec<smo::Outcome> = policies
            .iter()
            .map(|&rows| {
                smo::solve(
                    &cache,
                    &ds.y[1],
                    None,
                    None,
                    &smo::Settings {
                        rows,
                        ..settings(&p)
                    },
                    &par,
                )
            })
            .collect();
        for o in &outs[1..] {
            assert_eq!(o.coef, outs[0].coef);
            assert_eq!(o.bias, outs[0].bias);
            assert_eq!(o.iterations, outs[0].iterations);
        }
    }

    #[test]
    fn every_simd_path_gives_the_same_solution() {
        let ds = synth::rough(700, 10, 5, 0.05);
        let p = SvrParams {
            c: 10.0,
            ..SvrParams::default()
        };
        let cache = cache::RowCache::new(kernel::KernelData::new(&ds.x, ds.d, p.gamma), 64);
        let running = AtomicUsize::new(1);
        let par = smo::Par {
            running: &running,
            threads: 1,
        };
        let mut first: Option<smo::Outcome> = None;
        for path in simd::Path::all() {
            let s = smo::Settings {
                path,
                ..settings(&p)
            };
            let o = smo::solve(&cache, &ds.y[0], None, None, &s, &par);
            if let Some(f) = &first {
                assert_eq!(f.coef, o.coef, "{path:?}");
                assert_eq!(f.bias, o.bias);
                assert_eq!(f.obj, o.obj);
                assert_eq!(f.iterations, o.iterations);
            } else {
                first = Some(o);
            }
        }
    }
}
