//! The teacher reproduces the paper's timing on seeded random moves anywhere in the workspace.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use reach_shared::arm::workspace;
use reach_shared::control::Controller;
use reach_shared::glam::DVec3;
use reach_shared::runner::PlantOptions;
use reach_shared::scenario::{Move, Scenario};
use reach_shared::sim;

/// Random moves from rest, at least 0.15 m long.
fn random_moves(seed: u64, n: usize, damping: f64) -> Vec<Scenario> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::new();
    while out.len() < n {
        let a = workspace::sample(|| rng.random::<f64>());
        let b = workspace::sample(|| rng.random::<f64>());
        if (a - b).length() < 0.15 {
            continue;
        }
        out.push(Scenario {
            rate_hz: 1000.0,
            start: a.to_array(),
            adapt: false,
            moves: vec![Move {
                target: b.to_array(),
                damping,
                payload_kg: 0.0,
                switch_within_m: 0.0,
                timeout_s: 15.0,
            }],
        });
    }
    out
}

/// Moves on which the law stays inside the ±80 Nm limit must match the ideal timing within 1 %;
/// the clip bends the long ones (reported by `saturated_moves_are_the_long_ones`).
fn check(damping: f64, ideal_rise: f64) {
    let mut checked = 0;
    for (i, sc) in random_moves(42 + damping as u64, 40, damping)
        .iter()
        .enumerate()
    {
        let mut c = Controller::teacher();
        let r = sim::simulate(sc, &mut c, PlantOptions::default(), |_| Ok::<(), ()>(())).unwrap();
        let m = &r.moves[0];
        if m.max_torque >= 80.0 {
            continue;
        }
        checked += 1;
        assert!(m.duration_s < 15.0, "move {i} did not end still: {m:?}");
        assert!(
            (m.rise_s - ideal_rise).abs() <= 0.01 * ideal_rise,
            "move {i}: rise {} s vs {ideal_rise} s ({m:?})",
            m.rise_s
        );
        assert!(m.overshoot < 1e-6, "move {i}: overshoot {} m", m.overshoot);
        assert!(
            m.path_deviation < 1e-3,
            "move {i}: path {} m",
            m.path_deviation
        );
        assert!(
            m.final_error < 0.2e-3,
            "move {i}: final error {} m",
            m.final_error
        );
    }
    assert!(
        checked >= 25,
        "only {checked} of 40 moves stayed inside the torque limit"
    );
}

/// Which moves hit the torque limit: print them (run with --nocapture) and check that every
/// move shorter than 0.6 m stays inside it.
#[test]
fn saturated_moves_are_the_long_ones() {
    for damping in [450.0, 850.0] {
        for sc in random_moves(1000 + damping as u64, 60, damping) {
            let mut c = Controller::teacher();
            let r =
                sim::simulate(&sc, &mut c, PlantOptions::default(), |_| Ok::<(), ()>(())).unwrap();
            let m = &r.moves[0];
            if m.max_torque >= 80.0 {
                println!(
                    "C={damping}: {:.3} m move saturates, rise {:.3} s, path {:.1} mm, final {:.3} mm",
                    m.distance,
                    m.rise_s,
                    m.path_deviation * 1e3,
                    m.final_error * 1e3
                );
                assert!(m.distance > 0.6, "{m:?}");
            }
        }
    }
}

#[test]
fn rise_time_at_c450() {
    check(450.0, 0.86);
}

#[test]
fn rise_time_at_c850() {
    check(850.0, 1.80);
}

#[test]
fn simulation_is_bit_for_bit_repeatable() {
    let sc = &random_moves(7, 1, 600.0)[0];
    let run = || {
        let mut rows = Vec::new();
        let mut c = Controller::teacher();
        let opts = PlantOptions {
            acc_noise: 0.05,
            seed: 3,
            ..Default::default()
        };
        sim::simulate(sc, &mut c, opts, |r| {
            rows.push(*r);
            Ok::<(), ()>(())
        })
        .unwrap();
        rows
    };
    let a = run();
    let b = run();
    assert!(!a.is_empty());
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        let bits = |r: &reach_shared::log::LogRow| {
            let mut v = vec![r.t.to_bits()];
            v.extend(r.q.iter().chain(&r.qd).chain(&r.tau).map(|x| x.to_bits()));
            v
        };
        assert_eq!(bits(x), bits(y));
    }
}

#[test]
fn torque_is_clipped_to_80_nm() {
    // A far target with the tip pushed hard: the unclipped law asks for more than 80 Nm.
    let q = reach_shared::arm::inverse_kinematics(DVec3::new(0.2, -0.6, -0.3)).unwrap();
    let target = DVec3::new(0.3, 0.6, 0.4);
    let raw = reach_shared::teacher::torque_unclipped(
        &reach_shared::arm::Arm::NOMINAL,
        &q,
        &[3.0, -3.0, 3.0],
        target,
        450.0,
    );
    assert!(raw.iter().any(|t| t.abs() > 80.0), "{raw:?}");
    let t = reach_shared::teacher::torque(
        &reach_shared::arm::Arm::NOMINAL,
        &q,
        &[3.0, -3.0, 3.0],
        target,
        450.0,
    );
    assert!(t.iter().all(|t| t.abs() <= 80.0));
}
