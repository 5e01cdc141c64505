//! reach-svr against libsvm-rs (a port of LIBSVM) on the same ε-SVR problems:
//! dual objective, support-vector set, bias and held-out predictions.

use libsvm_rs::predict::predict;
use libsvm_rs::train::svm_train;
use libsvm_rs::{KernelType, SvmNode, SvmParameter, SvmProblem, SvmType};
use reach_svr::synth::{Dataset, arm_like, rough};
use reach_svr::{SvrParams, SvrSolution, fit_one, fit_three, gaussian};

fn nodes(x: &[f64]) -> Vec<SvmNode> {
    x.iter()
        .enumerate()
        .map(|(k, &v)| SvmNode {
            index: k as i32 + 1,
            value: v,
        })
        .collect()
}

struct Reference {
    coef: Vec<f64>,
    bias: f64,
    predictions: Vec<f64>,
}

fn reference(tr: &Dataset, y: &[f64], te: &Dataset, p: &SvrParams) -> Reference {
    libsvm_rs::set_quiet(true);
    let d = tr.d;
    let prob = SvmProblem {
        labels: y.to_vec(),
        instances: tr.x.chunks_exact(d).map(nodes).collect(),
    };
    let param = SvmParameter {
        svm_type: SvmType::EpsilonSvr,
        kernel_type: KernelType::Rbf,
        gamma: p.gamma,
        c: p.c,
        p: p.epsilon,
        eps: p.tol,
        cache_size: 100.0,
        shrinking: p.shrinking,
        ..Default::default()
    };
    let m = svm_train(&prob, &param);
    let mut coef = vec![0.0; tr.n];
    for (k, &i) in m.sv_indices.iter().enumerate() {
        coef[i - 1] = m.sv_coef[0][k];
    }
    let predictions =
        te.x.chunks_exact(d)
            .map(|r| predict(&m, &nodes(r)))
            .collect();
    Reference {
        coef,
        bias: -m.rho[0],
        predictions,
    }
}

/// `½βᵀKβ − yᵀβ + ε Σ|β|` in f64 with exact kernels.
fn exact_obj(tr: &Dataset, y: &[f64], coef: &[f64], p: &SvrParams) -> f64 {
    let d = tr.d;
    let sv: Vec<usize> = (0..tr.n).filter(|&i| coef[i] != 0.0).collect();
    let mut quad = 0.0;
    for &i in &sv {
        let xi = &tr.x[i * d..(i + 1) * d];
        let mut s = 0.0;
        for &j in &sv {
            s += coef[j] * gaussian(xi, &tr.x[j * d..(j + 1) * d], p.gamma);
        }
        quad += coef[i] * s;
    }
    0.5 * quad
        + sv.iter()
            .map(|&i| -y[i] * coef[i] + p.epsilon * coef[i].abs())
            .sum::<f64>()
}

fn check_against_reference(
    name: &str,
    tr: &Dataset,
    te: &Dataset,
    o: usize,
    ours: &SvrSolution,
    p: &SvrParams,
) {
    let y = &tr.y[o];
    let r = reference(tr, y, te, p);
    let obj_ours = exact_obj(tr, y, &ours.coef, p);
    let obj_ref = exact_obj(tr, y, &r.coef, p);
    let rel = (obj_ours - obj_ref).abs() / obj_ref.abs();
    let rel_reported = (ours.dual_objective - obj_ours).abs() / obj_ours.abs();
    let sv_ours: Vec<bool> = ours.coef.iter().map(|c| *c != 0.0).collect();
    let sv_ref: Vec<bool> = r.coef.iter().map(|c| *c != 0.0).collect();
    let n_sv = sv_ref.iter().filter(|b| **b).count();
    let sym_diff = sv_ours.iter().zip(&sv_ref).filter(|(a, b)| a != b).count();
    let max_pred =
        te.x.chunks_exact(tr.d)
            .zip(&r.predictions)
            .map(|(row, &want)| (ours.predict(&tr.x, tr.d, row, p.gamma) - want).abs())
            .fold(0.0f64, f64::max);
    eprintln!(
        "{name} output {o}: obj ours {obj_ours:.6} (reported {:.6}) ref {obj_ref:.6} rel {rel:.2e}; \
         SVs ref {n_sv}, symmetric difference {sym_diff}; bias {:.5} vs {:.5}; max |Δprediction| {max_pred:.2e}; iterations {}",
        ours.dual_objective, ours.bias, r.bias, ours.iterations
    );
    assert!(
        rel < 1e-3,
        "{name}: objective {obj_ours} vs libsvm-rs {obj_ref}"
    );
    assert!(
        rel_reported < 1e-3,
        "{name}: reported objective {} vs recomputed {obj_ours}",
        ours.dual_objective
    );
    assert!(
        sym_diff <= 8.max(n_sv / 100),
        "{name}: support sets differ in {sym_diff} of {n_sv} points"
    );
    assert!(
        max_pred < 1e-3,
        "{name}: held-out predictions differ by {max_pred}"
    );
    assert!(
        (ours.bias - r.bias).abs() < 5e-3,
        "{name}: bias {} vs {}",
        ours.bias,
        r.bias
    );
}

#[test]
fn one_output_matches_libsvm_rs() {
    let all = arm_like(1700, 10, 7, 0.003);
    let (tr, te) = (all.slice(0..1500), all.slice(1500..1700));
    let p = SvrParams::default();
    for o in 0..3 {
        let ours = fit_one(&tr.x, tr.d, &tr.y[o], &p);
        check_against_reference("arm_like", &tr, &te, o, &ours, &p);
    }
}

#[test]
fn hard_problem_without_shrinking_matches_libsvm_rs() {
    let all = rough(1200, 10, 3, 0.1);
    let (tr, te) = (all.slice(0..1000), all.slice(1000..1200));
    let p = SvrParams {
        c: 10.0,
        epsilon: 0.05,
        gamma: 0.2,
        shrinking: false,
        ..SvrParams::default()
    };
    let ours = fit_one(&tr.x, tr.d, &tr.y[1], &p);
    check_against_reference("rough/no-shrinking", &tr, &te, 1, &ours, &p);
}

#[test]
fn three_outputs_match_libsvm_rs_and_merge_correctly() {
    let all = arm_like(1400, 10, 11, 0.01);
    let (tr, te) = (all.slice(0..1200), all.slice(1200..1400));
    let p = SvrParams {
        cache_mb: 1, // ~200 rows of 1200: forces evictions in the shared cache
        ..SvrParams::default()
    };
    let fit = fit_three(&tr.x, tr.d, tr.ys(), &p);
    for o in 0..3 {
        check_against_reference("fit_three", &tr, &te, o, &fit.per_output[o], &p);
    }
    assert!(
        fit.cache.misses > 1200,
        "a 1 MiB cache must have evicted rows: {:?}",
        fit.cache
    );

    // The merged network is exactly the three solutions.
    assert!(fit.support.windows(2).all(|w| w[0] < w[1]));
    assert_eq!(fit.weights.len(), 3 * fit.support.len());
    for i in 0..tr.n {
        let pos = fit.support.binary_search(&i);
        for o in 0..3 {
            let c = fit.per_output[o].coef[i];
            match pos {
                Ok(s) => assert_eq!(fit.weights[3 * s + o], c),
                Err(_) => assert_eq!(c, 0.0),
            }
        }
    }
    let centers = fit.centers(&tr.x, tr.d);
    for row in te.x.chunks_exact(te.d).take(20) {
        let got = reach_svr::predict(row, &centers, tr.d, &fit.weights, fit.bias, p.gamma);
        for (g, s) in got.iter().zip(&fit.per_output) {
            let want = s.predict(&tr.x, tr.d, row, p.gamma);
            assert!((g - want).abs() < 1e-12);
        }
    }
}
