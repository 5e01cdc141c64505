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
use reach_shared::glam::DVec3;
use reach_shared::rbf::{EbpRates, RbfNetwork};
use reach_shared::runner::{MoveMetrics, PlantOptions, Runner};
use reach_shared::scenario::{Move, Scenario};
use reach_shared::sim;
use reach_shared::teacher;
use serde::Serialize;

use super::data::{Dataset, random_move};

/// A single move from rest at `start`, not adapting.
fn single_move(start: DVec3, target: DVec3, c: f64, payload: f64, timeout_s: f64) -> Scenario {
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
}

/// Seeded random single-move scenarios from rest.
pub fn random_moves(seed: u64, n: usize, payload: f64, timeout_s: f64) -> Vec<Scenario> {
    draw_moves(seed, n, 0.0, payload, timeout_s, |_| true)
}

/// `n` seeded single moves from rest (start uniform in the workspace, target and C as
/// [`random_move`] draws them) whose start passes `start_ok` and whose straight-line distance
/// is at least `min_dist` m. A start that fails is skipped before the target is drawn, and so are
/// the draws of shorter moves: `min_dist = 0` with a `start_ok` always true keeps every draw.
fn draw_moves(
    seed: u64,
    n: usize,
    min_dist: f64,
    payload: f64,
    timeout_s: f64,
    start_ok: impl Fn(DVec3) -> bool,
) -> Vec<Scenario> {
    draw_moves_where(seed, n, payload, timeout_s, start_ok, |s, t| {
        (t - s).length() >= min_dist
    })
}

/// `n` seeded single moves from rest whose start passes `start_ok` and whose start and target
/// pass `move_ok`: a start that fails is skipped before the target is drawn (so [`draw_moves`]
/// keeps the draws it always made).
fn draw_moves_where(
    seed: u64,
    n: usize,
    payload: f64,
    timeout_s: f64,
    start_ok: impl Fn(DVec3) -> bool,
    move_ok: impl Fn(DVec3, DVec3) -> bool,
) -> Vec<Scenario> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let start = workspace::sample(|| rng.random::<f64>());
        if !start_ok(start) {
            continue;
        }
        let (target, c) = random_move(&mut rng);
        if move_ok(start, target) {
            out.push(single_move(start, target, c, payload, timeout_s));
        }
    }
    out
}

/// The straight line's nearest approach to the yaw axis (world z), m: the distance from the
/// axis of the point of the segment `a`–`b` nearest to it in the horizontal plane.
pub fn line_rho(a: DVec3, b: DVec3) -> f64 {
    let (a, d) = (a.truncate(), (b - a).truncate());
    let len2 = d.length_squared();
    let t = if len2 > 0.0 {
        (-a.dot(d) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a + t * d).length()
}

/// Moves of the cross set ([`cross_moves`]): the straight line passes within this distance of
/// the yaw axis, m: the band where the frozen networks miss the goals most
/// (`scripts/axis_tails.py`, docs/learning.md).
pub const CROSS_RHO_M: f64 = 0.15;

/// `n` seeded moves from rest whose straight line passes within [`CROSS_RHO_M`] of the yaw
/// axis (the yaw joint must turn fast, about speed / distance, as the tip passes it); start,
/// target and C are drawn as in [`random_moves`], and the draws whose line keeps farther away
/// are skipped.
pub fn cross_moves(seed: u64, n: usize, payload: f64, timeout_s: f64) -> Vec<Scenario> {
    cross_moves_within(seed, n, payload, timeout_s, CROSS_RHO_M)
}

/// [`cross_moves`] with the line within `rho` m of the yaw axis instead of [`CROSS_RHO_M`] (the
/// recipe's `--cross-rho`); at [`CROSS_RHO_M`] the same moves as [`cross_moves`].
pub fn cross_moves_within(
    seed: u64,
    n: usize,
    payload: f64,
    timeout_s: f64,
    rho: f64,
) -> Vec<Scenario> {
    draw_moves_where(
        seed,
        n,
        payload,
        timeout_s,
        |_| true,
        |s, t| line_rho(s, t) <= rho,
    )
}

/// The outer edge of the near band ([`near_moves`]): lines that pass farther from the yaw axis
/// than the cross moves' distance but within this, m. On R18's four 1000-move screens (seed 777
/// in f64, 778–780 with `--precision f32`) the moves whose line passes 0.15–0.25 m from the
/// axis miss a per-move goal about 18 times as often as the moves that keep farther away (22
/// of 875 against 4 of 2805; the cross band: 34 of 316), seed 2024's move 16 among them. 200
/// such DAgger moves per round did not mend them (docs/learning.md, "The near band").
pub const NEAR_RHO_M: f64 = 0.25;

/// `n` seeded moves from rest whose straight line passes farther than `inner` m from the yaw
/// axis and within [`NEAR_RHO_M`]; start, target and C are drawn as in [`random_moves`] and the
/// other draws skipped. `inner` must be below [`NEAR_RHO_M`] (the band would be empty).
pub fn near_moves(seed: u64, n: usize, payload: f64, timeout_s: f64, inner: f64) -> Vec<Scenario> {
    debug_assert!(inner < NEAR_RHO_M || n == 0);
    draw_moves_where(
        seed,
        n,
        payload,
        timeout_s,
        |_| true,
        |s, t| {
            let rho = line_rho(s, t);
            rho > inner && rho <= NEAR_RHO_M
        },
    )
}

/// One validation move: the network against the teacher.
#[derive(Debug, Clone, Serialize)]
pub struct Compared {
    pub net: MoveMetrics,
    pub teacher: MoveMetrics,
    /// rise_net / rise_teacher − 1.
    pub rise_rel: f64,
}

/// Issue #3's per-move goals for the frozen network (docs/learning.md): final error below this,
/// m...
pub const GOAL_FINAL_M: f64 = 1e-3;
/// ...a rise time within this share of the teacher's on the same move, either way...
pub const GOAL_RISE_REL: f64 = 0.05;
/// ...an overshoot below this, m...
pub const GOAL_OVERSHOOT_M: f64 = 5e-4;
/// ...and a path within this of the straight line, m (and the arm not lost).
pub const GOAL_PATH_M: f64 = 1e-2;

impl Compared {
    /// The move meets every per-move goal at once (`scripts/screen_tails.py` counts the same):
    /// not lost, final error, rise, overshoot and path within the `GOAL_*` bounds. A move that
    /// never rose to 90 % (rise NaN or infinite) misses.
    pub fn meets_every_goal(&self) -> bool {
        let n = &self.net;
        !n.lost
            && n.final_error < GOAL_FINAL_M
            && self.rise_rel.abs() <= GOAL_RISE_REL
            && n.overshoot < GOAL_OVERSHOOT_M
            && n.path_deviation <= GOAL_PATH_M
    }
}

/// Summary over the validation set.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub moves: usize,
    /// Moves the network lost (the plant's protective stop caught them).
    pub lost: usize,
    /// Moves that meet every per-move goal ([`Compared::meets_every_goal`]).
    pub every_goal_met: usize,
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

/// The final error in mm for the tables. A move the network lost (the plant's protective stop
/// caught it, the recovery finished it) did not reach, whatever its final error: infinite.
pub fn final_mm(m: &MoveMetrics) -> f64 {
    if m.lost {
        f64::INFINITY
    } else {
        m.final_error * 1e3
    }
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

/// Runs every move with the frozen network and with the teacher. Each move is a run of its own,
/// so its metrics are renumbered by the move's place in `moves` (`validate --json`'s `index`).
pub fn compare(net: &RbfNetwork, moves: &[Scenario]) -> (Vec<Compared>, Summary) {
    let rows: Vec<Compared> = moves
        .par_iter()
        .enumerate()
        .map(|(i, sc)| {
            let run = |mut c: Controller| MoveMetrics {
                index: i as u32,
                ..sim::simulate(sc, &mut c, PlantOptions::default(), |_| Ok::<(), ()>(()))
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
    let finals: Vec<f64> = rows.iter().map(|r| final_mm(&r.net)).collect();
    let worst = |f: &dyn Fn(&Compared) -> f64| worst(rows.iter().map(f));
    let s = Summary {
        moves: rows.len(),
        lost: rows.iter().filter(|r| r.net.lost).count(),
        every_goal_met: rows.iter().filter(|r| r.meets_every_goal()).count(),
        reached_2_5mm: finals.iter().filter(|f| **f < 2.5).count(),
        median_final_mm: median(finals.clone()),
        worst_final_mm: worst(&|r| final_mm(&r.net)),
        worst_rise_rel: worst(&|r| r.rise_rel.abs()),
        worst_overshoot_mm: worst(&|r| r.net.overshoot * 1e3),
        worst_path_mm: worst(&|r| r.net.path_deviation * 1e3),
        teacher_worst_path_mm: worst(&|r| r.teacher.path_deviation * 1e3),
    };
    (rows, s)
}

/// Which moves `validate --set` draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MoveSet {
    /// Moves from rest anywhere in the workspace ([`random_moves`]; the documented validation
    /// set is seed 2024, and `--moves 100 --seed 555` the held-out screening set).
    Random,
    /// Only moves longer than [`LONG_MOVE_M`] (the ones where the teacher saturates).
    Long,
    /// Long moves from rest near the yaw axis ([`axis_moves`]), where the arm hangs or stands
    /// and the yaw joint's inertia nearly vanishes.
    Axis,
    /// Moves whose straight line passes within [`CROSS_RHO_M`] of the yaw axis
    /// ([`cross_moves`]), where the yaw joint turns fastest.
    Cross,
}

/// The validation moves of `set`: seeded, from rest, carrying `payload` kg (the network is not
/// told). `Random` draws exactly [`random_moves`].
pub fn validation_moves(
    set: MoveSet,
    seed: u64,
    n: usize,
    payload: f64,
    timeout_s: f64,
) -> Vec<Scenario> {
    match set {
        MoveSet::Random => random_moves(seed, n, payload, timeout_s),
        MoveSet::Long => draw_moves(seed, n, LONG_MOVE_M, payload, timeout_s, |_| true),
        MoveSet::Axis => draw_moves(seed, n, LONG_MOVE_M, payload, timeout_s, near_axis),
        MoveSet::Cross => cross_moves(seed, n, payload, timeout_s),
    }
}

/// A start of the axis moves: within [`AXIS_START_RHO_M`] of the yaw axis and at least
/// [`AXIS_START_Z_M`] above or below the shoulder.
fn near_axis(s: DVec3) -> bool {
    s.truncate().length() <= AXIS_START_RHO_M && s.z.abs() >= AXIS_START_Z_M
}

/// Seeded random moves from rest whose straight-line distance is at least `min_dist` m
/// (rejection sampling from the same start/target distribution as [`random_moves`]).
pub fn long_moves(seed: u64, n: usize, min_dist: f64, timeout_s: f64) -> Vec<Scenario> {
    draw_moves(seed, n, min_dist, 0.0, timeout_s, |_| true)
}

/// Distance above which a DAgger move counts as long (the moves where the teacher saturates).
pub const LONG_MOVE_M: f64 = 0.8;

/// Starts of the axis moves ([`DaggerRound::axis`]): within this distance of the yaw axis, m...
pub const AXIS_START_RHO_M: f64 = 0.3;
/// ...and at least this far above or below the shoulder, m (the arm hangs or stands along the
/// yaw axis, whose inertia nearly vanishes there).
pub const AXIS_START_Z_M: f64 = 0.4;

/// `n` seeded moves from rest longer than `min_dist` m whose start is near the yaw axis
/// (ρ ≤ [`AXIS_START_RHO_M`], |z| ≥ [`AXIS_START_Z_M`]); start, target and C are drawn as
/// in [`random_moves`], and the draws that miss either condition are skipped.
pub fn axis_moves(seed: u64, n: usize, min_dist: f64, timeout_s: f64) -> Vec<Scenario> {
    draw_moves(seed, n, min_dist, 0.0, timeout_s, near_axis)
}

/// Starts of the axis-start pool ([`teacher_axis_starts`]): within this distance of the yaw
/// axis, m. R17's frozen misses on its four 1000-move screens: of the 66 moves that stray more
/// than 10 mm from the line where the teacher does not, 46 pass 5 mm within the first 0.1 s, 44
/// of them from a start 0.10–0.35 m from the axis, where a quarter of the screens' moves start
/// and two thirds of their misses do (docs/learning.md, session 37).
pub const AXIS_START_POOL_RHO_M: f64 = 0.35;

/// The teacher's first `window_s` of `n` seeded moves from rest whose start lies within
/// [`AXIS_START_POOL_RHO_M`] of the yaw axis (any target, C as in [`random_moves`]), every
/// `stride`-th state labelled (the moves end at `window_s`: their timeout).
pub fn teacher_axis_starts(seed: u64, n: usize, window_s: f64, stride: usize) -> Dataset {
    let moves = draw_moves_where(
        seed,
        n,
        0.0,
        window_s,
        |s| s.truncate().length() <= AXIS_START_POOL_RHO_M,
        |_, _| true,
    );
    label_visits(&moves, stride, f64::INFINITY, Controller::teacher)
}

/// What one DAgger round drives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DaggerRound {
    /// Random moves from rest, no payload, frozen network.
    pub moves: usize,
    /// Extra moves longer than [`LONG_MOVE_M`] (rare in the uniform draw, and the ones the
    /// network loses), no payload, frozen network.
    pub long: usize,
    /// Extra long moves from rest near the yaw axis ([`axis_moves`]), no payload, frozen: the
    /// hanging starts where the shipped R8e lost the arm in the hour soak (docs/soak.md).
    pub axis: usize,
    /// Extra moves whose line passes near the yaw axis ([`cross_moves_within`] `cross_rho`), no
    /// payload, frozen.
    pub cross: usize,
    /// How near the yaw axis the lines of the `cross` moves pass, m ([`CROSS_RHO_M`] in the
    /// shipped recipe).
    pub cross_rho: f64,
    /// Extra moves whose line passes between `cross_rho` and [`NEAR_RHO_M`] from the yaw axis
    /// ([`near_moves`]), no payload, frozen.
    pub near: usize,
    /// Extra moves with a payload drawn from [0, 2] kg, half of them long, driven by the
    /// *adaptive* network (the states it visits while it learns a load are the ones the service
    /// meets in pick-and-place; the labels stay the nominal teacher's).
    pub payload: usize,
    /// Every `stride`-th visited state is labelled.
    pub stride: usize,
    /// An episode ends when a joint moves faster than this (rad/s): the network has left the
    /// region worth learning (the plant's protective stop is at 20 rad/s).
    pub max_speed: f64,
    /// EBP rate on weights and bias of the loaded moves ([`DAGGER_ETA`] in the shipped recipe).
    pub eta: f64,
    /// Each loaded move goes on with a release: a second move to a random target with the payload
    /// dropped, the network still adapted to the load (the free reach after a place in
    /// pick-and-place, where the service's network met states no fresh move visits).
    pub release: bool,
}

/// The EBP rate on weights and bias of the loaded DAgger moves in the shipped recipe: the
/// service's rate (R8e, shipped from 2026-12-17, was trained with it; docs/learning.md), pinned
/// here rather than taken from [`AdaptConfig::default`] so that tuning the service's rate does
/// not change what a recipe rebuilds.
pub const DAGGER_ETA: f64 = 6e-5;

/// The loaded DAgger moves' rate of the models up to R8 (J, R3, R8), whose files record no
/// `dagger_eta`: any other rate is recorded in the model's metadata, so `train --dagger-eta
/// 1.25e-4 --epsilon-nm 0.030,0.063,0.010` still rebuilds R8 byte for byte.
pub const DAGGER_ETA_UNRECORDED: f64 = 1.25e-4;

/// The adaptation of the loaded DAgger moves: weights and bias at `eta`, centers and γ at 1e-6.
pub fn dagger_adapt(eta: f64) -> AdaptConfig {
    AdaptConfig {
        rates: EbpRates {
            weights: eta,
            bias: eta,
            centers: 1e-6,
            gamma: 1e-6,
            max_step: 0.05,
            max_error: 0.1,
            nlms_delta: None,
            // No cap: the recipe's DAgger moves adapt as they did when the models were trained.
            max_gain: [f64::INFINITY; 3],
        },
        reset_error: 50.0,
        skip_saturated: true,
    }
}

/// DAgger: the network drives the moves of `r`; every `stride`-th state it visits is labelled
/// with the teacher's torque (nominal arm) and returned.
pub fn dagger_round(net: &RbfNetwork, seed: u64, r: &DaggerRound) -> Dataset {
    let mut scenarios = random_moves(seed, r.moves, 0.0, 8.0);
    scenarios.extend(long_moves(seed ^ 0x10_4e, r.long, LONG_MOVE_M, 8.0));
    // Drawn from their own stream: no axis moves leaves every other move as it was.
    scenarios.extend(axis_moves(seed ^ 0xa_c15, r.axis, LONG_MOVE_M, 8.0));
    scenarios.extend(cross_moves_within(
        seed ^ 0xc_2055,
        r.cross,
        0.0,
        8.0,
        r.cross_rho,
    ));
    // Their own stream too; with none, every other move keeps its place (and its label phase).
    scenarios.extend(near_moves(seed ^ 0x4e_a2, r.near, 0.0, 8.0, r.cross_rho));
    if r.payload > 0 {
        let half = r.payload / 2;
        let mut loaded = random_moves(seed ^ 0x9a_710a, r.payload - half, 0.0, 8.0);
        loaded.extend(long_moves(seed ^ 0x9a_1046, half, LONG_MOVE_M, 8.0));
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x6b_6b);
        for sc in &mut loaded {
            sc.adapt = true;
            sc.moves[0].payload_kg = 2.0 * rng.random::<f64>();
        }
        if r.release {
            let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x2e_1ea5e);
            for sc in &mut loaded {
                let (target, c) = random_move(&mut rng);
                let timeout_s = sc.moves[0].timeout_s;
                sc.moves.push(Move {
                    target: target.to_array(),
                    damping: c,
                    payload_kg: 0.0,
                    switch_within_m: 0.0,
                    timeout_s,
                });
            }
        }
        scenarios.extend(loaded);
    }
    label_visits(&scenarios, r.stride, r.max_speed, || {
        // Frozen on the unloaded moves (their scenarios do not adapt), adapting on the rest.
        Controller::rbf(net.clone(), dagger_adapt(r.eta))
    })
}

/// Runs each scenario under a controller from `law` and labels every `stride`-th state it
/// visits (phase: the scenario's place modulo `stride`) with the nominal teacher's torque; an
/// episode ends early when a joint moves faster than `max_speed` rad/s or a state is invalid.
/// The scenarios run in parallel and their rows are concatenated in order, so the rows for a set
/// are the same whatever the thread count.
fn label_visits(
    scenarios: &[Scenario],
    stride: usize,
    max_speed: f64,
    law: impl Fn() -> Controller + Sync,
) -> Dataset {
    let parts: Vec<Dataset> = scenarios
        .par_iter()
        .enumerate()
        .map(|(i, sc)| {
            let mut d = Dataset::default();
            let mut runner = Runner::new(sc.clone(), PlantOptions::default());
            let mut c = law();
            let phase = i % stride;
            while let Some(s) = runner.observe() {
                // A diverging network leaves the region worth learning: stop the episode there.
                if s.qd.iter().any(|v| v.abs() > max_speed) || s.validate().is_err() {
                    break;
                }
                let out = c.compute(&s);
                if (s.seq as usize) % stride == phase {
                    let tau = teacher::torque(
                        &Arm::NOMINAL,
                        &s.q,
                        &s.qd,
                        DVec3::from_array(s.target),
                        s.damping,
                    );
                    d.push(&reach_shared::control::network_input(&s), &tau);
                }
                runner.apply(out.tau, false);
                c.adapt(&s);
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

/// The teacher's own moves across the yaw axis: `n` moves from rest whose line passes within
/// `rho` m of it ([`cross_moves_within`], seeded by `seed`; the cross set's at [`CROSS_RHO_M`]),
/// driven by the teacher on the nominal arm, every `stride`-th state labelled. The random moves of the paper's procedure seldom pass the axis (about 2 % of
/// their rows have the tip within 0.15 m of it), so the fits see the teacher's path there from
/// few rows.
pub fn teacher_cross(seed: u64, n: usize, stride: usize, rho: f64) -> Dataset {
    label_visits(
        &cross_moves_within(seed, n, 0.0, 8.0, rho),
        stride,
        f64::INFINITY,
        Controller::teacher,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every per-move goal counts: one figure just past its bound, or a lost arm, or a rise that
    /// never came, misses; just inside every bound meets.
    #[test]
    fn every_goal_needs_each_of_the_five() {
        let m = MoveMetrics {
            index: 0,
            start: [0.0; 3],
            target: [0.0; 3],
            damping: 600.0,
            payload: 0.0,
            distance: 0.3,
            final_error: 0.99e-3,
            rise_s: 1.0,
            overshoot: 0.49e-3,
            path_deviation: 10e-3,
            duration_s: 2.0,
            max_torque: 10.0,
            max_joint_speed: 1.0,
            rest_ripple: 0.0,
            lost: false,
            off_track: false,
        };
        let c = |net: MoveMetrics, rise_rel: f64| Compared {
            net,
            teacher: m,
            rise_rel,
        };
        assert!(c(m, 0.05).meets_every_goal() && c(m, -0.05).meets_every_goal());
        for (what, net, rise) in [
            ("rise", m, 0.051),
            ("rise never came", m, f64::NAN),
            (
                "end",
                MoveMetrics {
                    final_error: 1e-3,
                    ..m
                },
                0.0,
            ),
            (
                "overshoot",
                MoveMetrics {
                    overshoot: 0.5e-3,
                    ..m
                },
                0.0,
            ),
            (
                "path",
                MoveMetrics {
                    path_deviation: 10.01e-3,
                    ..m
                },
                0.0,
            ),
            ("lost", MoveMetrics { lost: true, ..m }, 0.0),
        ] {
            assert!(!c(net, rise).meets_every_goal(), "{what}");
        }
    }

    #[test]
    fn axis_moves_start_near_the_yaw_axis_and_are_long() {
        let a = axis_moves(5, 50, LONG_MOVE_M, 8.0);
        assert_eq!(a.len(), 50);
        for sc in &a {
            let s = DVec3::from_array(sc.start);
            let t = DVec3::from_array(sc.moves[0].target);
            assert!(workspace::contains(s) && workspace::contains(t));
            assert!((s.x * s.x + s.y * s.y).sqrt() <= AXIS_START_RHO_M);
            assert!(s.z.abs() >= AXIS_START_Z_M);
            assert!((t - s).length() >= LONG_MOVE_M);
            assert!(!sc.adapt && sc.moves[0].payload_kg == 0.0);
        }
        // Seeded: the same draw again, another one on another seed.
        let same = axis_moves(5, 50, LONG_MOVE_M, 8.0);
        assert!(a.iter().zip(&same).all(|(x, y)| x.start == y.start));
        assert!(axis_moves(6, 1, LONG_MOVE_M, 8.0)[0].start != a[0].start);
        // Both ends of the axis are drawn: hanging and standing starts.
        assert!(a.iter().any(|sc| sc.start[2] < 0.0) && a.iter().any(|sc| sc.start[2] > 0.0));
    }

    #[test]
    fn cross_moves_pass_near_the_yaw_axis() {
        // line_rho: through the axis, beside it, and a segment that ends before its nearest point.
        let d = |x, y, z| DVec3::new(x, y, z);
        assert!(line_rho(d(0.3, 0.0, 0.0), d(-0.3, 0.0, 0.5)) < 1e-12);
        assert!((line_rho(d(0.3, 0.2, 0.0), d(-0.3, 0.2, -0.4)) - 0.2).abs() < 1e-12);
        assert!((line_rho(d(0.3, 0.4, 0.0), d(0.6, 0.4, 0.0)) - 0.5).abs() < 1e-12);
        let c = cross_moves(3, 40, 0.0, 8.0);
        assert_eq!(c.len(), 40);
        for sc in &c {
            let s = DVec3::from_array(sc.start);
            let t = DVec3::from_array(sc.moves[0].target);
            assert!(workspace::contains(s) && workspace::contains(t));
            assert!(line_rho(s, t) <= CROSS_RHO_M);
            assert!(!sc.adapt && sc.moves[0].payload_kg == 0.0);
        }
        // The uniform draw mostly keeps farther away: the cross set is a region, not all moves.
        let r = random_moves(3, 200, 0.0, 8.0);
        let near = r
            .iter()
            .filter(|sc| {
                line_rho(
                    DVec3::from_array(sc.start),
                    DVec3::from_array(sc.moves[0].target),
                ) <= CROSS_RHO_M
            })
            .count();
        assert!(near > 0 && near < 60, "{near} of 200 near the axis");
        // The recipe's `--cross-rho`: the cross set's moves at its distance, nearer lines below.
        assert_eq!(cross_moves_within(3, 40, 0.0, 8.0, CROSS_RHO_M), c);
        for sc in &cross_moves_within(3, 40, 0.0, 8.0, 0.08) {
            let s = DVec3::from_array(sc.start);
            let t = DVec3::from_array(sc.moves[0].target);
            assert!(workspace::contains(s) && workspace::contains(t));
            assert!(line_rho(s, t) <= 0.08);
        }
    }

    /// The near band's moves pass the axis beyond the cross moves' distance and within
    /// [`NEAR_RHO_M`], seeded; none asked, none drawn.
    #[test]
    fn near_moves_pass_the_axis_between_the_cross_band_and_its_edge() {
        let n = near_moves(5, 40, 0.0, 8.0, CROSS_RHO_M);
        assert_eq!(n.len(), 40);
        for sc in &n {
            let s = DVec3::from_array(sc.start);
            let t = DVec3::from_array(sc.moves[0].target);
            assert!(workspace::contains(s) && workspace::contains(t));
            let rho = line_rho(s, t);
            assert!(
                rho > CROSS_RHO_M && rho <= NEAR_RHO_M,
                "line {rho} m from the axis"
            );
            assert!(!sc.adapt && sc.moves[0].payload_kg == 0.0);
        }
        assert_eq!(near_moves(5, 40, 0.0, 8.0, CROSS_RHO_M), n);
        assert_ne!(near_moves(6, 40, 0.0, 8.0, CROSS_RHO_M), n);
        assert!(near_moves(5, 0, 0.0, 8.0, CROSS_RHO_M).is_empty());
    }

    /// Every move of a compared set runs on its own, yet its figures carry its place in the set
    /// (`validate --json`'s `index`), for the network and the teacher alike.
    #[test]
    fn compared_moves_are_numbered_by_their_place_in_the_set() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/default.safetensors");
        let model = reach_shared::model::Model::load(std::path::Path::new(path)).unwrap();
        // Short timeouts: only the numbering is asked about, not the reach.
        let moves = random_moves(2024, 4, 0.0, 0.02);
        let (rows, s) = compare(&model.network(), &moves);
        assert_eq!(s.moves, 4);
        for (i, r) in rows.iter().enumerate() {
            assert_eq!((r.net.index, r.teacher.index), (i as u32, i as u32));
            // The metrics' start is the tip at the IK's rest pose: the drawn start to rounding.
            let d = DVec3::from_array(r.net.start) - DVec3::from_array(moves[i].start);
            assert!(d.length() < 1e-12, "move {i} starts {d:?} off its draw");
        }
    }

    /// `validate --set`: random is the documented set's draw; long, axis and cross are the
    /// DAgger draws of the same seed, with the payload asked for.
    #[test]
    fn validation_sets_draw_what_they_say() {
        let starts = |v: &[Scenario]| v.iter().map(|sc| sc.start).collect::<Vec<_>>();
        let r = validation_moves(MoveSet::Random, 2024, 24, 0.0, 15.0);
        assert_eq!(starts(&r), starts(&random_moves(2024, 24, 0.0, 15.0)));
        let l = validation_moves(MoveSet::Long, 9, 10, 0.0, 15.0);
        assert_eq!(starts(&l), starts(&long_moves(9, 10, LONG_MOVE_M, 15.0)));
        let a = validation_moves(MoveSet::Axis, 9, 10, 1.5, 15.0);
        let plain = axis_moves(9, 10, LONG_MOVE_M, 15.0);
        assert_eq!(starts(&a), starts(&plain));
        for (sc, p) in a.iter().zip(&plain) {
            assert_eq!(sc.moves[0].target, p.moves[0].target);
            assert_eq!(sc.moves[0].payload_kg, 1.5);
        }
        let x = validation_moves(MoveSet::Cross, 9, 10, 0.0, 15.0);
        assert_eq!(starts(&x), starts(&cross_moves(9, 10, 0.0, 15.0)));
    }
}
