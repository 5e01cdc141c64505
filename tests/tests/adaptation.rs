//! The shipped model, in-process: frozen it misses under an unknown payload; adapting (EBP with
//! input reassignment) it reaches, and the pick-and-place cycle places and ends within 1 mm, also
//! ten cycles back to back without the errors growing.

use std::path::PathBuf;

use reach_shared::control::{AdaptConfig, Controller};
use reach_shared::model::Model;
use reach_shared::runner::{MoveMetrics, PlantOptions};
use reach_shared::scenario::Scenario;
use reach_shared::sim;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn run(scenario: &str, adapt: bool, noise: f64) -> Vec<MoveMetrics> {
    let model = Model::load(&root().join("models/default.safetensors")).expect("shipped model");
    let mut sc = Scenario::load(&root().join("scenarios").join(scenario)).expect("scenario");
    sc.adapt = adapt;
    let mut c = Controller::rbf(model.network(), AdaptConfig::default());
    let opts = PlantOptions {
        acc_noise: noise,
        seed: 5,
        ..PlantOptions::default()
    };
    sim::simulate(&sc, &mut c, opts, |_| Ok::<(), ()>(()))
        .unwrap()
        .moves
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
        let m = run("pick-and-place.toml", true, noise);
        assert_eq!(m.len(), 5);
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
