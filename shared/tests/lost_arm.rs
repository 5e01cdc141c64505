//! A controller that loses the arm: the plant's protective stop brakes it (no NaN, no runaway),
//! hands it back once it rests, and wound-up joints stay acceptable to the controller.

use reach_shared::control::{AdaptConfig, Controller, network_input};
use reach_shared::hold::{Brake, HoldEvent, SafeHold, SpeedLimit};
use reach_shared::msg::StateSample;
use reach_shared::rbf::{RbfNetwork, RbfParams};
use reach_shared::runner::PlantOptions;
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
    })
}

fn scenario() -> Scenario {
    Scenario::parse(
        "rate_hz = 1000\nstart = [0.3, -0.2, -0.3]\n[[move]]\ntarget = [0.45, 0.25, 0.1]\n\
         damping = 650\ntimeout_s = 20\n",
    )
    .unwrap()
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
    let limit = SpeedLimit {
        speed_limit: 20.0,
        rest_speed: 0.05,
        rest_periods: 3,
    };
    let mut s = reach_shared::arm::JointState {
        q: [0.1, -0.2, -0.5],
        qd: [0.0; 3],
    };
    let mut h = SafeHold::new(Brake::default(), 2, limit, &s, 0.0);
    assert_eq!(h.monitor(&s), HoldEvent::None);
    s.qd = [0.0, 20.5, 0.0];
    assert_eq!(h.monitor(&s), HoldEvent::StopEntered);
    assert!(h.stopped());
    // The controller's answer is ignored (brake instead) but it is not a miss.
    let (tau, missed, _) = h.torque(Some([1.0, 2.0, 3.0]), &s, 0.0);
    assert!(!missed && tau != [1.0, 2.0, 3.0]);
    s.qd = [0.0; 3];
    assert_eq!(h.monitor(&s), HoldEvent::None);
    assert_eq!(h.monitor(&s), HoldEvent::None);
    assert_eq!(h.monitor(&s), HoldEvent::StopReleased);
    let (tau, missed, _) = h.torque(Some([1.0, 2.0, 3.0]), &s, 0.0);
    assert!(!missed && tau == [1.0, 2.0, 3.0]);
    assert_eq!(h.counts.protective_stops, 1);
    assert_eq!(h.counts.misses, 0);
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
