//! `--precision f32` on the shipped model: its torques stay within a small bound of f64's
//! along the moves the teacher drives, the frozen f32 network still reaches, and the f32 run is
//! repeatable to the bit.

use std::path::PathBuf;

use reach_shared::control::{AdaptConfig, Controller};
use reach_shared::model::Model;
use reach_shared::rbf::{DIM, Precision};
use reach_shared::runner::PlantOptions;
use reach_shared::scenario::Scenario;
use reach_shared::sim;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn model() -> Model {
    Model::load(&root().join("models/default.safetensors")).expect("shipped model")
}

/// The log rows of a frozen run of `scenario` with the shipped model at precision `p`.
fn frozen_run(scenario: &str, p: Precision) -> Vec<reach_shared::log::LogRow> {
    let sc = Scenario::load(&root().join("scenarios").join(scenario)).expect("scenario");
    let mut c = Controller::rbf(model().network().with_precision(p), AdaptConfig::default());
    let mut rows = Vec::new();
    sim::simulate(&sc, &mut c, PlantOptions::default(), |r| {
        rows.push(*r);
        Ok::<(), ()>(())
    })
    .unwrap();
    rows
}

#[test]
fn f32_torques_of_the_shipped_model_stay_near_f64s_along_the_teachers_moves() {
    // The states of Fig. 3's moves as the teacher drives them (moving, and at rest on the
    // target, where the centers crowd and Σ|w|φ is largest).
    let sc = Scenario::load(&root().join("scenarios/fig3.toml")).expect("scenario");
    let mut t = Controller::teacher();
    let mut states: Vec<[f64; DIM]> = Vec::new();
    sim::simulate(&sc, &mut t, PlantOptions::default(), |r| {
        let e = [0, 1, 2].map(|k| r.tip[k] - r.target[k]);
        states.push([
            r.q[0], r.q[1], r.q[2], r.qd[0], r.qd[1], r.qd[2], e[0], e[1], e[2], r.damping,
        ]);
        Ok::<(), ()>(())
    })
    .unwrap();
    assert!(states.len() > 1000);
    let mut a = model().network();
    let mut b = a.clone().with_precision(Precision::F32);
    let mut worst = 0.0f64;
    for x in &states {
        let (ta, tb) = (a.predict(x), b.predict(x));
        for o in 0..3 {
            worst = worst.max((ta[o] - tb[o]).abs());
        }
    }
    eprintln!(
        "worst |tau_f32 - tau_f64| over {} states: {worst:.3e} Nm",
        states.len()
    );
    assert!(worst > 0.0, "the f32 kernel must have run");
    assert!(worst < 0.02, "f32 torques {worst} Nm off f64's");
}

#[test]
fn the_frozen_f32_network_reaches_and_repeats_to_the_bit() {
    let a = frozen_run("fig3.toml", Precision::F32);
    let b = frozen_run("fig3.toml", Precision::F32);
    assert_eq!(a.len(), b.len());
    for (ra, rb) in a.iter().zip(&b) {
        assert_eq!(
            ra.tau.map(f64::to_bits),
            rb.tau.map(f64::to_bits),
            "t {}",
            ra.t
        );
    }
    let last = a.last().unwrap();
    let err = (0..3)
        .map(|k| (last.tip[k] - last.target[k]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(err < 1e-3, "final error {err} m");
}
