//! Closed-loop validation on a fixed, seeded set of random moves from rest, and DAgger rounds.
//!
//! Each validation move starts at rest at a random workspace point and reaches a random target
//! with a random C in [450, 850]; the learned network and the teacher run the same move, and the
//! network's figures are compared with the teacher's.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use reach_shared::arm::{Arm, workspace};
use reach_shared::control::{AdaptConfig, Controller};
use reach_shared::rbf::RbfNetwork;
use reach_shared::runner::{MoveMetrics, PlantOptions, Runner};
use reach_shared::scenario::{Move, Scenario};
use reach_shared::sim;
use reach_shared::teacher;
use serde::Serialize;

use super::data::{Dataset, random_move};

/// Seeded random single-move scenarios from rest.
pub fn random_moves(seed: u64, n: usize, payload: f64, timeout_s: f64) -> Vec<Scenario> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let start = workspace::sample(|| rng.random::<f64>());
            let (target, c) = random_move(&mut rng);
            Scenario {
                rate_hz: 1000.0,
                start: start.to_array(),
                adapt: false,
                moves: vec![Move {
                    target: target.to_array(),
                    damping: c,
                    payload_kg: payload,
                    switch_within_m: 0.0,
                    timeout_s,
                }],
            }
        })
        .collect()
}

/// One validation move: the network against the teacher.
#[derive(Debug, Clone, Serialize)]
pub struct Compared {
    pub net: MoveMetrics,
    pub teacher: MoveMetrics,
    /// rise_net / rise_teacher − 1.
    pub rise_rel: f64,
}

/// Summary over the validation set.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub moves: usize,
    /// Moves with final error below 2.5 mm (the paper's figure).
    pub reached_2_5mm: usize,
    pub median_final_mm: f64,
    pub worst_final_mm: f64,
    pub worst_rise_rel: f64,
    pub worst_overshoot_mm: f64,
    pub worst_path_mm: f64,
    /// The same moves under the teacher, for reference.
    pub teacher_worst_path_mm: f64,
}

/// The median (upper one for an even count), NaN for no values.
pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// The largest value, NaN if any is NaN (a move that never reached counts as worst).
pub fn worst(v: impl IntoIterator<Item = f64>) -> f64 {
    v.into_iter().fold(0.0f64, |a, b| {
        if a.is_nan() || b.is_nan() {
            f64::NAN
        } else {
            a.max(b)
        }
    })
}

/// Runs every move with the frozen network and with the teacher.
pub fn compare(net: &RbfNetwork, moves: &[Scenario]) -> (Vec<Compared>, Summary) {
    let rows: Vec<Compared> = moves
        .par_iter()
        .map(|sc| {
            let run = |mut c: Controller| {
                sim::simulate(sc, &mut c, PlantOptions::default(), |_| Ok::<(), ()>(()))
                    .unwrap()
                    .moves[0]
            };
            let n = run(Controller::rbf(net.clone(), AdaptConfig::default()));
            let t = run(Controller::teacher());
            Compared {
                net: n,
                teacher: t,
                rise_rel: n.rise_s / t.rise_s - 1.0,
            }
        })
        .collect();
    let finals: Vec<f64> = rows.iter().map(|r| r.net.final_error * 1e3).collect();
    let worst = |f: &dyn Fn(&Compared) -> f64| worst(rows.iter().map(f));
    let s = Summary {
        moves: rows.len(),
        reached_2_5mm: finals.iter().filter(|f| **f < 2.5).count(),
        median_final_mm: median(finals.clone()),
        worst_final_mm: worst(&|r| r.net.final_error * 1e3),
        worst_rise_rel: worst(&|r| r.rise_rel.abs()),
        worst_overshoot_mm: worst(&|r| r.net.overshoot * 1e3),
        worst_path_mm: worst(&|r| r.net.path_deviation * 1e3),
        teacher_worst_path_mm: worst(&|r| r.teacher.path_deviation * 1e3),
    };
    (rows, s)
}

/// DAgger: the network drives `moves` random moves from rest; every `stride`-th state it visits
/// is labelled with the teacher's torque (nominal arm) and returned.
pub fn dagger_round(net: &RbfNetwork, seed: u64, moves: usize, stride: usize) -> Dataset {
    let scenarios = random_moves(seed, moves, 0.0, 8.0);
    let parts: Vec<Dataset> = scenarios
        .par_iter()
        .enumerate()
        .map(|(i, sc)| {
            let mut d = Dataset::default();
            let mut runner = Runner::new(sc.clone(), PlantOptions::default());
            let mut c = Controller::rbf(net.clone(), AdaptConfig::default());
            let phase = i % stride;
            while let Some(s) = runner.observe() {
                // A diverging network leaves the region worth learning: stop the episode there.
                if s.qd.iter().any(|v| v.abs() > 10.0) || s.validate().is_err() {
                    break;
                }
                let out = c.compute(&s);
                if (s.seq as usize) % stride == phase {
                    let tau = teacher::torque(
                        &Arm::NOMINAL,
                        &s.q,
                        &s.qd,
                        reach_shared::glam::DVec3::from_array(s.target),
                        s.damping,
                    );
                    d.push(&reach_shared::control::network_input(&s), &tau);
                }
                runner.apply(out.tau, false);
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
