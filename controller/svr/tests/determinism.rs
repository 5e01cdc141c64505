//! Results do not depend on thread count, cache size, or on solving the
//! outputs together or one at a time.

use reach_svr::synth::arm_like;
use reach_svr::{RbfFit, SvrParams, fit_one, fit_three};

fn same(a: &RbfFit, b: &RbfFit) {
    assert_eq!(a.support, b.support);
    assert_eq!(a.weights, b.weights);
    assert_eq!(a.bias, b.bias);
    assert_eq!(a.per_output, b.per_output);
}

#[test]
fn independent_of_threads_cache_size_and_grouping() {
    let ds = arm_like(1000, 10, 21, 0.01);
    let p = SvrParams::default();
    let run = |threads: usize, p: &SvrParams| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool")
            .install(|| fit_three(&ds.x, ds.d, ds.ys(), p))
    };
    let base = run(2, &p);
    same(&base, &run(1, &p));
    same(&base, &run(4, &p));
    // A tiny cache (evictions, recomputed rows) changes nothing but speed.
    let small = SvrParams {
        cache_mb: 1,
        ..p.clone()
    };
    same(&base, &run(2, &small));
    for o in 0..3 {
        let one = fit_one(&ds.x, ds.d, &ds.y[o], &p);
        assert_eq!(one, base.per_output[o], "fit_one vs fit_three output {o}");
    }
}

#[test]
fn shrinking_changes_only_the_path_not_the_optimum() {
    let ds = arm_like(1000, 10, 4, 0.01);
    let on = fit_one(&ds.x, ds.d, &ds.y[2], &SvrParams::default());
    let off = fit_one(
        &ds.x,
        ds.d,
        &ds.y[2],
        &SvrParams {
            shrinking: false,
            ..SvrParams::default()
        },
    );
    let rel = (on.dual_objective - off.dual_objective).abs() / off.dual_objective.abs();
    assert!(
        rel < 1e-4,
        "{} vs {}",
        on.dual_objective,
        off.dual_objective
    );
}

#[test]
fn edge_cases() {
    let p = SvrParams::default();
    // Empty problem.
    let s = fit_one(&[], 3, &[], &p);
    assert!(s.coef.is_empty() && s.bias == 0.0);
    // One point: β = 0 (inside the tube after the bias), bias = y.
    let s = fit_one(&[0.5, -0.5], 2, &[2.0], &p);
    assert_eq!(s.coef, vec![0.0]);
    assert!((s.bias - 2.0).abs() <= p.epsilon + 1e-12, "{}", s.bias);
    // Constant targets: no support vectors, bias = the constant.
    let x: Vec<f64> = (0..60).map(|v| (v as f64 * 0.37).sin()).collect();
    let s = fit_one(&x, 3, &[1.5; 20], &p);
    assert!(s.coef.iter().all(|c| *c == 0.0));
    assert!((s.bias - 1.5).abs() <= p.epsilon + 1e-12);
    // Any input dimension works (here 3), and the fit interpolates within ε-ish.
    let y: Vec<f64> = x
        .chunks_exact(3)
        .map(|r| r[0] - 0.5 * r[1] * r[2])
        .collect();
    let s = fit_one(&x, 3, &y, &p);
    let worst = x
        .chunks_exact(3)
        .zip(&y)
        .map(|(r, &t)| (s.predict(&x, 3, r, p.gamma) - t).abs())
        .fold(0.0f64, f64::max);
    assert!(worst < 0.05, "training residual {worst}");
    // max_iter is honoured.
    let capped = fit_one(
        &x,
        3,
        &y,
        &SvrParams {
            max_iter: 5,
            ..p.clone()
        },
    );
    assert_eq!(capped.iterations, 5);
}
