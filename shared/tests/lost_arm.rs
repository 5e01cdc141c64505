//! A controller that loses the arm: the plant's protective stop brakes it (no NaN, no runaway),
//! hands it back once it rests, and wound-up joints stay acceptable to the controller. A lost
//! arm that swings slowly is stopped too, by the track monitor.

use reach_shared::arm::JointState;
use reach_shared::control::{AdaptConfig, Controller, network_input};
use reach_shared::hold::{Brake, HoldEvent, SafeHold, StopCause, StopLimits, segment_distance_sq};
use reach_shared::msg::StateSample;
use reach_shared::msg::torque_flags;
use reach_shared::rbf::{RbfNetwork, RbfParams};
use reach_shared::runner::{PlantOptions, Runner};
use reach_shared::scenario::Scenario;
use reach_shared::sim;

/// A "network" far from any data: one center nowhere near the arm, so it outputs its bias, a
/// constant torque that throws the arm around (what a lost network does).
fn constant_torque_net(tau: [f64; 3]) -> RbfNetwork {
    RbfNetwork::new(&RbfParams {
        centers: vec![1e3; 10],
        weights: vec![0.0; 3],
        bias: [0.0; 3],
        gamma: 0.05,
        input_mean: [0.0; 10],
        input_scale: [1.0; 10],
        output_mean: tau,
        output_scale: [1.0; 3],
        frame: Default::default(),
        yaw_scale: None,
    })
}

fn scenario() -> Scenario {
    Scenario::parse(
        "rate_hz = 1000\nstart = [0.3, -0.2, -0.3]\n[[move]]\ntarget = [0.45, 0.25, 0.1]\n\
         damping = 650\ntimeout_s = 20\n",
    )
    .unwrap()
}

/// The limits of the monitor tests (20 rad/s, 0.5 m, rest below 0.05 rad/s for
/// `rest_periods`), a state of move 0 from (0.3, 0.1, 0) to (0.4, 0.2, 0.1) moving at `qd`, and
/// a hold started in it.
fn monitor_setup(rest_periods: u32, qd: [f64; 3]) -> (StopLimits, StateSample, SafeHold) {
    let limit = StopLimits {
        speed_limit: 20.0,
        track_limit: 0.5,
        rest_speed: 0.05,
        rest_periods,
    };
    let s = StateSample {
        q: [0.1, -0.2, -0.5],
        qd,
        tip: [0.3, 0.1, 0.0],
        target: [0.4, 0.2, 0.1],
        ..StateSample::ZERO
    };
    let h = SafeHold::new(Brake::default(), 2, limit, &joint_state(&s), 0.0);
    (limit, s, h)
}

fn joint_state(s: &StateSample) -> JointState {
    JointState { q: s.q, qd: s.qd }
}

#[test]
fn a_lost_arm_is_stopped_and_never_goes_nan() {
    let mut c = Controller::rbf(
        constant_torque_net([30.0, -60.0, 40.0]),
        AdaptConfig::default(),
    );
    let mut max_qd = 0.0f64;
    let mut stopped_rows = 0;
    let mut rows = 0;
    let r = sim::simulate(&scenario(), &mut c, PlantOptions::default(), |row| {
        rows += 1;
        assert!(
            row.q
                .iter()
                .chain(&row.qd)
                .chain(&row.tau)
                .all(|v| v.is_finite()),
            "non-finite row {row:?}"
        );
        max_qd = row.qd.iter().fold(max_qd, |m, v| m.max(v.abs()));
        // The brake torque (not the network's constant one) while stopped.
        if row.tau != [30.0, -60.0, 40.0] {
            stopped_rows += 1;
        }
        Ok::<_, ()>(())
    })
    .unwrap();
    assert_eq!(r.samples, 20_000);
    assert!(
        rows == 20_000 && stopped_rows > 1000,
        "{stopped_rows} braked rows"
    );
    // The brake catches the arm within a few periods of passing 20 rad/s.
    assert!(max_qd < 40.0, "max |q̇| {max_qd}");
    // Each stop is seen by the controller; with a constant torque it happens again and again.
    assert!(c.counters().protective_stops >= 2, "{:?}", c.counters());
}

#[test]
fn protective_stop_enters_above_the_limit_and_releases_at_rest() {
    let (_, mut s, mut h) = monitor_setup(3, [0.0; 3]);
    assert_eq!(h.monitor(&s), HoldEvent::None);
    s.qd = [0.0, 20.5, 0.0];
    assert_eq!(h.monitor(&s), HoldEvent::StopEntered(StopCause::Speed));
    assert!(h.stopped());
    // The controller's answer is ignored (brake instead) but it is not a miss.
    let (tau, missed, _) = h.torque(Some([1.0, 2.0, 3.0]), &joint_state(&s), 0.0);
    assert!(!missed && tau != [1.0, 2.0, 3.0]);
    s.qd = [0.0; 3];
    assert_eq!(h.monitor(&s), HoldEvent::None);
    assert_eq!(h.monitor(&s), HoldEvent::None);
    assert_eq!(h.monitor(&s), HoldEvent::StopReleased);
    let (tau, missed, _) = h.torque(Some([1.0, 2.0, 3.0]), &joint_state(&s), 0.0);
    assert!(!missed && tau == [1.0, 2.0, 3.0]);
    assert_eq!(h.counts.protective_stops, 1);
    assert_eq!(h.counts.track_stops, 0);
    assert_eq!(h.counts.misses, 0);
}

#[test]
fn segment_distance_is_to_the_nearest_point_of_the_segment() {
    use glam::DVec3;
    let (a, b) = (DVec3::ZERO, DVec3::new(1.0, 0.0, 0.0));
    let d = |p: [f64; 3]| segment_distance_sq(DVec3::from_array(p), a, b).sqrt();
    assert_eq!(d([0.5, 0.3, 0.0]), 0.3);
    assert_eq!(d([0.5, 0.0, -0.4]), 0.4);
    // Beyond either end: the distance to that end (an overshoot counts).
    assert_eq!(d([1.6, 0.0, 0.0]), 0.6000000000000001);
    assert_eq!(d([-0.3, 0.4, 0.0]), 0.5);
    // A move of length zero: the distance to its start.
    assert_eq!(segment_distance_sq(DVec3::ONE, a, a), 3.0);
}

#[test]
fn track_monitor_stops_an_arm_off_its_line_and_waits_while_it_recovers() {
    // Move 0 from (0.3, 0.1, 0) to (0.4, 0.2, 0.1); the tip wanders below it, slowly.
    let (limit, mut s, mut h) = monitor_setup(2, [0.0, 3.0, 0.0]);
    assert_eq!(h.monitor(&s), HoldEvent::None, "anchors the segment");
    s.tip = [0.3, 0.1, -0.49];
    assert_eq!(h.monitor(&s), HoldEvent::None, "0.49 m off: within");
    s.tip = [0.3, 0.1, -0.51];
    assert_eq!(h.monitor(&s), HoldEvent::StopEntered(StopCause::Track));
    assert_eq!((h.counts.protective_stops, h.counts.track_stops), (1, 1));
    // At rest: released; the controller then answers with its recovery move, which may go
    // anywhere: no stop.
    s.qd = [0.0; 3];
    h.monitor(&s);
    assert_eq!(h.monitor(&s), HoldEvent::StopReleased);
    h.answer_flags(torque_flags::RECOVERING);
    s.tip = [0.9, -0.5, -0.6];
    assert_eq!(h.monitor(&s), HoldEvent::None);
    assert!(!h.stopped());
    // The law takes over where the recovery left the tip: the segment starts there.
    h.answer_flags(0);
    s.tip = [0.35, 0.15, 0.05];
    assert_eq!(h.monitor(&s), HoldEvent::None, "re-anchored");
    s.tip = [0.35, 0.15, -0.3];
    assert_eq!(h.monitor(&s), HoldEvent::None, "0.35 m off the new segment");
    // A new move anchors its own segment, whatever the last one's.
    s.move_index = 1;
    s.tip = [0.0, -0.6, 0.0];
    assert_eq!(h.monitor(&s), HoldEvent::None);
    // Off: never trips.
    let mut off = SafeHold::new(
        Brake::default(),
        2,
        StopLimits {
            track_limit: 0.0,
            ..limit
        },
        &joint_state(&s),
        0.0,
    );
    off.monitor(&s);
    s.tip = [5.0, 5.0, 5.0];
    assert_eq!(off.monitor(&s), HoldEvent::None);
}

/// With no torque at all the arm swings under gravity like a pendulum: lost, but slower than
/// the speed monitor's 20 rad/s. Only the track monitor stops it.
#[test]
fn a_slow_lost_arm_is_stopped_by_the_track_monitor() {
    let sc = scenario();
    let limits = StopLimits {
        track_limit: 0.0,
        ..StopLimits::default_at(sc.rate_hz)
    };
    // Speed monitor alone: the arm swings far off the line for seconds and is never stopped.
    let mut r = Runner::new(sc.clone(), PlantOptions::default());
    let mut h = SafeHold::new(Brake::default(), 2, limits, r.state(), r.payload());
    let (mut worst_off, mut max_qd) = (0.0f64, 0.0f64);
    let start = reach_shared::arm::Geometry::new(&r.state().q).tip;
    let target = glam::DVec3::from_array(sc.moves[0].target);
    for _ in 0..5000 {
        let Some(s) = r.observe() else { break };
        assert_eq!(h.monitor(&s), HoldEvent::None);
        let (tau, _, _) = h.torque(Some([0.0; 3]), r.state(), r.payload());
        r.apply(tau, false);
        let d = segment_distance_sq(glam::DVec3::from_array(s.tip), start, target).sqrt();
        worst_off = worst_off.max(d);
        max_qd = s.qd.iter().fold(max_qd, |m, v| m.max(v.abs()));
    }
    assert!(max_qd < 20.0, "{max_qd} rad/s");
    assert!(worst_off > 0.5, "{worst_off} m");
    assert_eq!(h.counts.protective_stops, 0);

    // The in-process loop with the defaults: the track monitor stops it, again after every
    // hand-back (the network still gives no torque), and the tip stays near the limit.
    let mut c = Controller::rbf(constant_torque_net([0.0; 3]), AdaptConfig::default());
    let mut worst = 0.0f64;
    let res = sim::simulate(&sc, &mut c, PlantOptions::default(), |row| {
        let d = segment_distance_sq(glam::DVec3::from_array(row.tip), start, target).sqrt();
        worst = worst.max(d);
        Ok::<_, ()>(())
    })
    .unwrap();
    assert!(res.moves[0].lost);
    assert!(c.counters().protective_stops >= 1, "{:?}", c.counters());
    assert!(c.counters().recovery_samples > 0, "{:?}", c.counters());
    assert!(worst < 0.6, "{worst} m off the line");
}

#[test]
fn wound_joints_are_accepted_and_look_the_same_to_the_network() {
    let base = StateSample {
        q: [0.4, -0.3, -1.2],
        tip: [0.3, 0.1, 0.0],
        target: [0.4, 0.2, 0.1],
        damping: 650.0,
        ..StateSample::ZERO
    };
    let mut wound = base;
    let turns = [4.0, -2.0, 5.0];
    for (q, t) in wound.q.iter_mut().zip(turns) {
        *q += t * std::f64::consts::TAU;
    }
    assert!(wound.q[0] > 20.0, "past the old 20 rad bound");
    assert_eq!(wound.validate(), Ok(()));
    let (a, b) = (network_input(&base), network_input(&wound));
    for d in 0..10 {
        assert!(
            (a[d] - b[d]).abs() < 1e-12,
            "input {d}: {} vs {}",
            a[d],
            b[d]
        );
    }
    // In range: the same bits (wrapping changes nothing for a normal run).
    assert_eq!(a[..3], base.q[..]);
    // Absurd stays absurd.
    let mut absurd = base;
    absurd.q[0] = 1e6;
    assert!(absurd.validate().is_err());
}

/// A plant at rest at (0.25, −0.15, −0.35) carrying `payload` kg on a move to `target`, and a
/// controller whose network gives no torque (so every torque it answers is the recovery's).
fn recovery_setup(payload: f64, target: [f64; 3]) -> (Runner, Controller) {
    let sc = Scenario::parse(&format!(
        "rate_hz = 1000\nstart = [0.25, -0.15, -0.35]\n[[move]]\ntarget = {target:?}\n\
         damping = 650\ntimeout_s = 20\npayload_kg = {payload}\n"
    ))
    .unwrap();
    let c = Controller::rbf(constant_torque_net([0.0; 3]), AdaptConfig::default());
    (Runner::new(sc, PlantOptions::default()), c)
}

/// The controller's answer to `s`, which must be a recovery torque.
fn recovery_answer(c: &mut Controller, s: &StateSample) -> [f64; 3] {
    let out = c.compute(s);
    assert!(out.flags & torque_flags::RECOVERING != 0, "not recovering");
    out.tau
}

/// The recovery after a stop, carrying `payload` kg it was not told about, from rest at the
/// scenario's start towards its target: (seconds until it hands back to the law or None, tip
/// error then in m).
fn recover_with(payload: f64, target: [f64; 3]) -> (Option<f64>, f64) {
    let (mut r, mut c) = recovery_setup(payload, target);
    let off =
        |s: &StateSample| glam::DVec3::from_array(s.tip).distance(glam::DVec3::from_array(target));
    let mut first = true;
    while let Some(mut s) = r.observe() {
        if first {
            // The plant's stop has just released: the controller saw it and recovers.
            s.flags |= reach_shared::msg::state_flags::PROTECTIVE_STOP;
            first = false;
        }
        let out = c.compute(&s);
        if out.flags & torque_flags::RECOVERING == 0 {
            return (Some(s.t), off(&s));
        }
        r.apply(out.tau, false);
        if s.t > 10.0 {
            return (None, off(&s));
        }
    }
    unreachable!("the move cannot end before it hands back or times out")
}

#[test]
fn the_recovery_reaches_its_target_under_an_unknown_payload() {
    // The arm stretched out forward and low: 2 kg at the tip sags the nominal brake law by more
    // than its 0.15 rad hand-back tolerance (0.29 rad on the elbow); the integral action takes
    // the sag out.
    let target = [0.5, 0.1, -0.2];
    for payload in [0.0, 1.0, 2.0] {
        let (handed_back, err) = recover_with(payload, target);
        let t = handed_back
            .unwrap_or_else(|| panic!("{payload} kg: still recovering after 10 s, {err} m off"));
        assert!(t < 4.0, "{payload} kg: handed back after {t} s");
        // Measured: 0 and 1 kg rest inside the 0.15 rad tolerance at once (3.5 and 56 mm off,
        // after 0.73 and 0.71 s: the integral never switches on); 2 kg rests outside it, and
        // the integral brings it in: 9.4 mm off after 1.83 s. Without it, 2 kg never handed back.
        assert!(err < 0.1, "{payload} kg: {err} m off at the hand-back");
    }
}

#[test]
fn the_recovery_integral_starts_afresh_at_a_new_move() {
    // Carrying 2 kg, the recovery rests short of its goal and switches its integral on.
    let (mut r, mut c) = recovery_setup(2.0, [0.5, 0.1, -0.2]);
    let stop = reach_shared::msg::state_flags::PROTECTIVE_STOP;
    let mut last = StateSample::ZERO;
    for k in 0..1500 {
        let mut s = r.observe().unwrap();
        if k == 0 {
            s.flags |= stop;
        }
        let out = c.compute(&s);
        assert!(
            out.flags & torque_flags::RECOVERING != 0,
            "handed back at {k}"
        );
        r.apply(out.tau, false);
        last = s;
    }
    let fresh_answer = |s: &StateSample| {
        let mut f = Controller::rbf(constant_torque_net([0.0; 3]), AdaptConfig::default());
        f.compute(&StateSample { flags: stop, ..*s }).tau
    };
    // Still the first move: the integral is on, so the torque is not a fresh recovery's.
    let same = StateSample {
        t: last.t + 0.001,
        seq: last.seq + 1,
        ..last
    };
    assert_ne!(recovery_answer(&mut c, &same), fresh_answer(&same));
    // The same state, but of the next move with another target: the torque is a fresh
    // recovery's; the old goal's integral is gone.
    let next = StateSample {
        move_index: 1,
        target: [0.4, -0.2, 0.1],
        t: last.t + 0.002,
        seq: last.seq + 2,
        ..last
    };
    assert_eq!(recovery_answer(&mut c, &next), fresh_answer(&next));
}
