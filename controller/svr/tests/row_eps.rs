//! Per-row tubes (`fit_three_with_eps`): the same solution as `fit_three` when every row has
//! the same ε, the KKT conditions of the per-row dual at the solution, and a tighter fit
//! where the tube is narrower. Per-output tubes (`fit_three_with_output_eps`): each output is
//! the plain fit at its own ε. Tubes per row and output (`fit_three_with_row_output_eps`):
//! each output is the per-row fit with its own rows' tubes.

use reach_svr::synth::arm_like;
use reach_svr::{
    SvrParams, fit_one, fit_three, fit_three_with_eps, fit_three_with_output_eps,
    fit_three_with_row_output_eps, predict,
};

#[test]
fn output_tubes_are_plain_fits_at_their_own_epsilon() {
    let ds = arm_like(900, 10, 8, 0.01);
    let p = SvrParams::default();
    let a = fit_three(&ds.x, ds.d, ds.ys(), &p);
    let same = fit_three_with_output_eps(&ds.x, ds.d, ds.ys(), &p, [p.epsilon; 3]);
    assert_eq!(a.support, same.support);
    assert_eq!(a.weights, same.weights);
    assert_eq!(a.per_output, same.per_output);
    // Output 2 with a tube ten times narrower: outputs 0 and 1 are unchanged, output 2 is
    // `fit_one` at that ε, with more support vectors and a tighter fit of its rows.
    let narrow = SvrParams {
        epsilon: p.epsilon / 10.0,
        ..p.clone()
    };
    let b = fit_three_with_output_eps(
        &ds.x,
        ds.d,
        ds.ys(),
        &p,
        [p.epsilon, p.epsilon, narrow.epsilon],
    );
    assert_eq!(b.per_output[0], a.per_output[0]);
    assert_eq!(b.per_output[1], a.per_output[1]);
    let one = fit_one(&ds.x, ds.d, &ds.y[2], &narrow);
    assert_eq!(b.per_output[2].coef, one.coef);
    assert_eq!(b.per_output[2].bias, one.bias);
    let nsv = |c: &[f64]| c.iter().filter(|v| **v != 0.0).count();
    assert!(nsv(&b.per_output[2].coef) > nsv(&a.per_output[2].coef));
    let sse = |f: &reach_svr::RbfFit| {
        let centers = f.centers(&ds.x, ds.d);
        (0..900)
            .map(|i| {
                let x = &ds.x[i * ds.d..(i + 1) * ds.d];
                (predict(x, &centers, ds.d, &f.weights, f.bias, p.gamma)[2] - ds.y[2][i]).powi(2)
            })
            .sum::<f64>()
    };
    assert!(sse(&b) < sse(&a), "{} vs {}", sse(&b), sse(&a));
}

#[test]
fn uniform_row_tubes_are_the_plain_fit() {
    let ds = arm_like(900, 10, 8, 0.01);
    let p = SvrParams::default();
    let a = fit_three(&ds.x, ds.d, ds.ys(), &p);
    let b = fit_three_with_eps(&ds.x, ds.d, ds.ys(), &p, &vec![p.epsilon; 900]);
    assert_eq!(a.support, b.support);
    assert_eq!(a.weights, b.weights);
    assert_eq!(a.bias, b.bias);
    assert_eq!(a.per_output, b.per_output);
}

#[test]
fn row_tubes_meet_the_kkt_conditions_and_tighten_the_fit() {
    let n = 1000;
    let ds = arm_like(n, 10, 12, 0.002);
    let p = SvrParams {
        epsilon: 0.05,
        tol: 1e-4,
        ..SvrParams::default()
    };
    // Every third row gets a tube ten times narrower.
    let eps: Vec<f64> = (0..n)
        .map(|i| if i % 3 == 0 { 0.005 } else { 0.05 })
        .collect();
    let wide = fit_three(&ds.x, ds.d, ds.ys(), &p);
    let fit = fit_three_with_eps(&ds.x, ds.d, ds.ys(), &p, &eps);
    let centers = fit.centers(&ds.x, ds.d);
    let (mut tight_wide, mut tight_row) = (0.0, 0.0);
    let centers_wide = wide.centers(&ds.x, ds.d);
    for o in 0..3 {
        let sol = &fit.per_output[o];
        for (i, &e) in eps.iter().enumerate() {
            let x = &ds.x[i * ds.d..(i + 1) * ds.d];
            let f = predict(x, &centers, ds.d, &fit.weights, fit.bias, p.gamma)[o];
            // Residual r = f − y; with β = α − α*: β = 0 ⇒ |r| ≤ ε_i, 0 < β < C ⇒ r = −ε_i,
            // β = C ⇒ r ≤ −ε_i, and the mirror images for β < 0 (up to the stopping tolerance).
            let r = f - ds.y[o][i];
            let (b, tol) = (sol.coef[i], 2e-3);
            if b == 0.0 {
                assert!(r.abs() <= e + tol, "out {o} row {i}: β 0, r {r}, ε {e}");
            } else if b > 0.0 && b < p.c {
                assert!((r + e).abs() <= tol, "out {o} row {i}: β {b}, r {r}, ε {e}");
            } else if b >= p.c {
                assert!(r <= -e + tol, "out {o} row {i}: β C, r {r}, ε {e}");
            } else if b < 0.0 && b > -p.c {
                assert!((r - e).abs() <= tol, "out {o} row {i}: β {b}, r {r}, ε {e}");
            } else {
                assert!(r >= e - tol, "out {o} row {i}: β −C, r {r}, ε {e}");
            }
            if i % 3 == 0 {
                let fw = predict(x, &centers_wide, ds.d, &wide.weights, wide.bias, p.gamma)[o];
                tight_wide += (fw - ds.y[o][i]).powi(2);
                tight_row += r * r;
            }
        }
    }
    assert!(
        tight_row < 0.5 * tight_wide,
        "narrow-tube rows: squared error {tight_row} with their tube, {tight_wide} without"
    );
}

#[test]
fn row_and_output_tubes_are_per_row_fits_per_output() {
    let n = 900;
    let ds = arm_like(n, 10, 8, 0.01);
    let p = SvrParams::default();
    let rows = |narrow: f64| -> Vec<f64> {
        (0..n)
            .map(|i| if i % 4 == 0 { narrow } else { p.epsilon })
            .collect()
    };
    let (e0, e2) = (rows(p.epsilon / 2.0), rows(p.epsilon / 8.0));
    // The same rows' tubes on every output: the per-row fit, bit for bit.
    let same = fit_three_with_row_output_eps(&ds.x, ds.d, ds.ys(), &p, [&e0, &e0, &e0]);
    let a = fit_three_with_eps(&ds.x, ds.d, ds.ys(), &p, &e0);
    assert_eq!(same.support, a.support);
    assert_eq!(same.weights, a.weights);
    assert_eq!(same.per_output, a.per_output);
    // Different tubes per output: output 0 as above, output 2 the per-row fit at its own.
    let plain = vec![p.epsilon; n];
    let b = fit_three_with_row_output_eps(&ds.x, ds.d, ds.ys(), &p, [&e0, &plain, &e2]);
    let c = fit_three_with_eps(&ds.x, ds.d, ds.ys(), &p, &e2);
    assert_eq!(b.per_output[0], a.per_output[0]);
    assert_eq!(
        b.per_output[1],
        fit_three(&ds.x, ds.d, ds.ys(), &p).per_output[1]
    );
    assert_eq!(b.per_output[2], c.per_output[2]);
    assert_ne!(b.per_output[2], a.per_output[2]);
}
