//! The shipped model, in-process: frozen it misses under an unknown payload; adapting (EBP with
//! input reassignment) it reaches, and the pick-and-place cycle places and ends within 1 mm, also
//! ten cycles back to back without the errors growing, and at rest the adapting network's torque
//! holds still (no chatter at the sample rate).

use std::path::PathBuf;

use reach_shared::control::{AdaptConfig, Controller};
use reach_shared::log::LogRow;
use reach_shared::model::Model;
use reach_shared::runner::{MoveMetrics, PlantOptions};
use reach_shared::scenario::Scenario;
use reach_shared::sim;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn run(scenario: &str, adapt: bool, noise: f64) -> Vec<MoveMetrics> {
    run_logged(scenario, adapt, noise, |_| ())
}

fn run_logged(
    scenario: &str,
    adapt: bool,
    noise: f64,
    mut on_row: impl FnMut(&LogRow),
) -> Vec<MoveMetrics> {
    let model = Model::load(&root().join("models/default.safetensors")).expect("shipped model");
    let mut sc = Scenario::load(&root().join("scenarios").join(scenario)).expect("scenario");
    sc.adapt = adapt;
    let mut c = Controller::rbf(model.network(), AdaptConfig::default());
    let opts = PlantOptions {
        acc_noise: noise,
        seed: 5,
        ..PlantOptions::default()
    };
    sim::simulate(&sc, &mut c, opts, |r| {
        on_row(r);
        Ok::<(), ()>(())
    })
    .unwrap()
    .moves
}

/// Per move, the largest |τ_{k+1} − 2τ_k + τ_{k−1}| (any joint, Nm) over its last `tail` samples.
/// A torque that settles smoothly has a second difference near 0 there; the EBP loop ringing at
/// a fifth of the sample rate (the chatter the gain cap removed) had 0.3–0.35 Nm on joint 1.
fn tail_chatter(rows: &[(u32, [f64; 3])], moves: usize, tail: usize) -> Vec<f64> {
    (0..moves as u32)
        .map(|m| {
            let tau: Vec<[f64; 3]> = rows.iter().filter(|r| r.0 == m).map(|r| r.1).collect();
            let from = tau.len().saturating_sub(tail).max(1);
            (from..tau.len().saturating_sub(1))
                .flat_map(|k| (0..3).map(move |j| (k, j)))
                .map(|(k, j)| (tau[k + 1][j] - 2.0 * tau[k][j] + tau[k - 1][j]).abs())
                .fold(0.0, f64::max)
        })
        .collect()
}

#[test]
fn one_kilogram_frozen_misses_adaptive_reaches() {
    let frozen = &run("payload-1kg.toml", false, 0.0)[0];
    let adaptive = &run("payload-1kg.toml", true, 0.0)[0];
    assert!(frozen.final_error > 0.02, "frozen: {frozen:?}");
    assert!(adaptive.final_error < 1e-3, "adaptive: {adaptive:?}");
    assert!(adaptive.overshoot < 0.5e-3, "adaptive: {adaptive:?}");
}

#[test]
fn pick_and_place_places_within_a_millimetre_with_noise() {
    for noise in [0.0, 0.05] {
        let mut rows = Vec::new();
        let m = run_logged("pick-and-place.toml", true, noise, |r| {
            rows.push((r.move_index, r.tau))
        });
        assert_eq!(m.len(), 5);
        if noise == 0.0 {
            // At rest on each target the torque holds still: without the gain cap the free
            // reach after the release (move 4) rang at 200 Hz with 0.35 Nm on joint 1.
            let chatter = tail_chatter(&rows, m.len(), 500);
            for i in [0, 3, 4] {
                let c = chatter[i];
                assert!(
                    c < 0.01,
                    "move {i}: torque second difference {c} Nm at rest"
                );
                // The tracker's RMS over the rows within 1 mm says the same.
                assert!(m[i].rest_ripple < 1e-3, "move {i}: {:?}", m[i]);
            }
        }
        // Move 3 is the place (1 kg): the goal, below 1 mm (2 mm with noise), no overshoot.
        let lim = if noise > 0.0 { 2e-3 } else { 1e-3 };
        assert!(m[3].final_error < lim, "noise {noise}, place: {:?}", m[3]);
        assert!(m[3].overshoot < 0.5e-3, "noise {noise}, place: {:?}", m[3]);
        // The first free reach and the free reach after the release: the issue's < 1 mm at the
        // end (2 mm with noise) and no overshoot (below 0.1 mm).
        for i in [0, 4] {
            assert!(
                m[i].final_error < lim,
                "noise {noise}, move {i}: {:?}",
                m[i]
            );
            assert!(m[i].overshoot < 1e-4, "noise {noise}, move {i}: {:?}", m[i]);
        }
    }
}

#[test]
fn ten_pick_and_place_cycles_back_to_back_do_not_grow() {
    let sc = Scenario::load(&root().join("scenarios/pick-and-place-10.toml")).unwrap();
    let m = run("pick-and-place-10.toml", true, 0.0);
    assert_eq!(m.len(), sc.moves.len());
    // Every move that ends at its target (not a waypoint passed at 50 mm): below 1 mm, no
    // overshoot, nothing lost.
    let ends: Vec<usize> = (0..m.len())
        .filter(|&i| sc.moves[i].switch_within_m == 0.0)
        .collect();
    assert!(ends.len() >= 30, "{} end moves", ends.len());
    for &i in &ends {
        assert!(!m[i].lost, "move {i} lost: {:?}", m[i]);
        assert!(m[i].final_error < 1e-3, "move {i}: {:?}", m[i]);
        assert!(m[i].overshoot < 1e-4, "move {i}: {:?}", m[i]);
        // The torque holds still at rest (`MoveMetrics::rest_ripple`): about 1e-7 Nm with the
        // gain cap; without it the ten free reaches after a release rang at 0.1–0.23 Nm RMS.
        assert!(
            m[i].rest_ripple < 0.01,
            "move {i} rings at rest: {:?}",
            m[i]
        );
    }
    // No growth: the last third of the run is no worse than the first third (plus 0.05 mm).
    let third = ends.len() / 3;
    let worst = |ix: &[usize]| ix.iter().map(|&i| m[i].final_error).fold(0.0, f64::max);
    let (first, last) = (worst(&ends[..third]), worst(&ends[ends.len() - third..]));
    assert!(
        last <= first + 5e-5,
        "errors grow: first third {first}, last third {last}"
    );
}
