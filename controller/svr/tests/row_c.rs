//! Box constraints per row (`fit_three_with_row_c`): the plain fit when every row has the same
//! C, the KKT conditions of the weighted dual at the solution (each β within its own bound),
//! and a tighter fit of the rows whose bound is raised.

use reach_svr::synth::arm_like;
use reach_svr::{SvrParams, fit_three_with_output_eps, fit_three_with_row_c, predict};

#[test]
fn uniform_row_bounds_are_the_plain_fit() {
    let ds = arm_like(900, 10, 8, 0.01);
    let p = SvrParams::default();
    let eps = [p.epsilon, p.epsilon / 2.0, p.epsilon * 2.0];
    let a = fit_three_with_output_eps(&ds.x, ds.d, ds.ys(), &p, eps);
    let b = fit_three_with_row_c(&ds.x, ds.d, ds.ys(), &p, eps, &vec![p.c; 900]);
    assert_eq!(a.support, b.support);
    assert_eq!(a.weights, b.weights);
    assert_eq!(a.bias, b.bias);
    assert_eq!(a.per_output, b.per_output);
}

#[test]
fn row_bounds_meet_the_kkt_conditions_and_tighten_the_fit() {
    let n = 1000;
    let ds = arm_like(n, 10, 12, 0.002);
    // A small C binds many rows; every third row gets a bound 20 times larger.
    let p = SvrParams {
        c: 0.5,
        epsilon: 0.01,
        tol: 1e-4,
        ..SvrParams::default()
    };
    let c_rows: Vec<f64> = (0..n)
        .map(|i| if i % 3 == 0 { 10.0 } else { p.c })
        .collect();
    let eps = [p.epsilon; 3];
    let plain = fit_three_with_output_eps(&ds.x, ds.d, ds.ys(), &p, eps);
    let fit = fit_three_with_row_c(&ds.x, ds.d, ds.ys(), &p, eps, &c_rows);
    let centers = fit.centers(&ds.x, ds.d);
    let centers_plain = plain.centers(&ds.x, ds.d);
    let (mut raised_plain, mut raised_row, mut at_bound) = (0.0, 0.0, 0);
    for o in 0..3 {
        let sol = &fit.per_output[o];
        for (i, &c) in c_rows.iter().enumerate() {
            let x = &ds.x[i * ds.d..(i + 1) * ds.d];
            let f = predict(x, &centers, ds.d, &fit.weights, fit.bias, p.gamma)[o];
            // Residual r = f − y, β = α − α*: β = 0 ⇒ |r| ≤ ε, 0 < β < C_i ⇒ r = −ε,
            // β = C_i ⇒ r ≤ −ε, and the mirror images for β < 0 (up to the stopping tolerance).
            let (r, b, e, tol) = (f - ds.y[o][i], sol.coef[i], p.epsilon, 2e-3);
            assert!(b.abs() <= c, "out {o} row {i}: β {b} beyond its bound {c}");
            if b == 0.0 {
                assert!(r.abs() <= e + tol, "out {o} row {i}: β 0, r {r}");
            } else if b > 0.0 && b < c {
                assert!((r + e).abs() <= tol, "out {o} row {i}: β {b}, r {r}");
            } else if b >= c {
                at_bound += 1;
                assert!(r <= -e + tol, "out {o} row {i}: β C_i, r {r}");
            } else if b > -c {
                assert!((r - e).abs() <= tol, "out {o} row {i}: β {b}, r {r}");
            } else {
                at_bound += 1;
                assert!(r >= e - tol, "out {o} row {i}: β −C_i, r {r}");
            }
            if i % 3 == 0 {
                let fp = predict(x, &centers_plain, ds.d, &plain.weights, plain.bias, p.gamma)[o];
                raised_plain += (fp - ds.y[o][i]).powi(2);
                raised_row += r * r;
            }
        }
    }
    assert!(
        at_bound > 100,
        "only {at_bound} variables at their bound: C binds too little"
    );
    assert!(
        raised_row < 0.5 * raised_plain,
        "rows with the raised bound: squared error {raised_row}, {raised_plain} at the plain C"
    );
}
