//! NaN, Inf and absurd values in state samples: the controller does not pass them on. It answers
//! with the safe torque (gravity compensation at the last valid configuration) and the
//! `SAFE_TORQUE` flag, counts the refused states, and does not adapt on them.
//!
//! Checked on `reach_shared::control::Controller` directly and end to end: this test acts as the
//! plant (through reach-ipc) and publishes crafted states to a running `reach-controller run`.

#[path = "faults_common.rs"]
mod common;

use std::time::{Duration, Instant};

use common::*;
use reach_shared::arm::{Arm, Geometry, inverse_kinematics};
use reach_shared::control::{AdaptConfig, Controller};
use reach_shared::glam::DVec3;
use reach_shared::msg::{StateSample, state_flags, torque_flags};
use reach_shared::rbf::RbfNetwork;

/// A valid state at rest at `tip`, target a little away.
fn valid(seq: u64, plant_id: u64, tip: [f64; 3]) -> StateSample {
    let q = inverse_kinematics(DVec3::from_array(tip)).unwrap();
    StateSample {
        seq,
        plant_id,
        t: seq as f64 / 200.0,
        q,
        tip,
        target: [tip[0] + 0.05, tip[1], tip[2]],
        damping: 600.0,
        flags: state_flags::ADAPT,
        ..StateSample::ZERO
    }
}

/// Bad variants of a valid state, with a name.
fn corruptions(s: &StateSample) -> Vec<(&'static str, StateSample)> {
    let mut v = Vec::new();
    let mut add = |name, f: &dyn Fn(&mut StateSample)| {
        let mut b = *s;
        f(&mut b);
        v.push((name, b));
    };
    add("q NaN", &|b| b.q[1] = f64::NAN);
    add("qd +Inf", &|b| b.qd[0] = f64::INFINITY);
    add("tip -Inf", &|b| b.tip[2] = f64::NEG_INFINITY);
    add("tip_vel NaN", &|b| b.tip_vel[0] = f64::NAN);
    add("tip_acc NaN", &|b| b.tip_acc[1] = f64::NAN);
    add("tip_vel_prev Inf", &|b| b.tip_vel_prev[2] = f64::INFINITY);
    add("target NaN", &|b| b.target[0] = f64::NAN);
    add("damping NaN", &|b| b.damping = f64::NAN);
    add("t Inf", &|b| b.t = f64::INFINITY);
    add("q absurd", &|b| b.q[0] = 1e6);
    add("qd absurd", &|b| b.qd[2] = -5e3);
    add("tip absurd", &|b| b.tip[0] = 1e3);
    add("target absurd", &|b| b.target[1] = -1e9);
    add("tip_acc absurd", &|b| b.tip_acc[0] = 1e7);
    add("damping zero", &|b| b.damping = 0.0);
    add("damping absurd", &|b| b.damping = 1e12);
    add("everything NaN", &|b| {
        b.q = [f64::NAN; 3];
        b.qd = [f64::NAN; 3];
        b.tip = [f64::NAN; 3];
    });
    v
}

fn safe_torque_at(q: &[f64; 3]) -> [f64; 3] {
    reach_shared::teacher::clip(Arm::NOMINAL.gravity(&Geometry::new(q)).to_array())
}

#[test]
fn badinput_controller_refuses_non_finite_and_absurd_states() {
    let net = RbfNetwork::new(&synthetic_params());
    for mut c in [
        Controller::teacher(),
        Controller::rbf(net.clone(), AdaptConfig::default()),
    ] {
        // Before any valid sample the safe torque is zero.
        let s0 = valid(0, 1, [0.4, 0.0, -0.2]);
        for (name, bad) in corruptions(&s0) {
            let out = c.compute(&bad);
            assert_eq!(out.tau, [0.0; 3], "{name}");
            assert_ne!(out.flags & torque_flags::SAFE_TORQUE, 0, "{name}");
        }
        let n_bad = corruptions(&s0).len() as u64;
        assert_eq!(c.counters().rejected, n_bad);
        // After valid samples: gravity compensation at the last valid q, and no adaptation on
        // (or right after) a refused state.
        let s1 = valid(1, 1, [0.4, 0.0, -0.2]);
        let s2 = valid(2, 1, [0.41, 0.0, -0.2]);
        for s in [&s1, &s2] {
            let out = c.compute(s);
            assert_eq!(out.flags & torque_flags::SAFE_TORQUE, 0);
            assert!(out.tau.iter().all(|x| x.is_finite()));
            c.adapt(s);
        }
        let before = c.network().map(|n| (n.bias, n.gamma));
        for (k, (name, bad)) in corruptions(&s2).into_iter().enumerate() {
            let mut bad = bad;
            bad.seq = 3 + k as u64;
            let out = c.compute(&bad);
            assert_eq!(out.tau, safe_torque_at(&s2.q), "{name}");
            assert_ne!(out.flags & torque_flags::SAFE_TORQUE, 0, "{name}");
            assert_eq!(
                c.adapt(&bad),
                reach_shared::control::AdaptOutcome::Skipped,
                "{name}"
            );
        }
        assert_eq!(c.counters().rejected, 2 * n_bad);
        assert_eq!(c.network().map(|n| (n.bias, n.gamma)), before);
        // The first valid state after the bad ones: a normal torque, still no adaptation (no pair).
        let s3 = valid(100, 1, [0.41, 0.0, -0.2]);
        assert_eq!(c.compute(&s3).flags & torque_flags::SAFE_TORQUE, 0);
        assert_eq!(c.adapt(&s3), reach_shared::control::AdaptOutcome::Skipped);
    }
}

#[test]
fn badinput_controller_daemon_answers_bad_states_with_the_safe_torque() {
    use reach_ipc::iceoryx2::port::update_connections::UpdateConnections;
    use reach_ipc::transport::{self, PlantPorts, Services, publish, receive_newest};
    let _g = serial();
    let (_, ctrl, _) = bins();
    let dir = TempDir::new("badstate");
    let pfx = prefix("badstate");
    let deadline = Instant::now() + WATCHDOG;
    let csum = dir.path("c.json");
    let model = dir.path("m.safetensors");
    reach_shared::model::Model {
        params: synthetic_params(),
        metadata: Default::default(),
    }
    .save(&model)
    .unwrap();
    let mut c = Proc::spawn(
        "controller",
        &ctrl,
        &[
            "run",
            "--controller",
            "rbf",
            "--model",
            model.to_str().unwrap(),
            "--wait",
            "event",
            "--service-prefix",
            &pfx,
            "--summary",
            csum.to_str().unwrap(),
        ],
        &dir,
    );
    c.wait_for_text("real-time setup", deadline);

    // This test is the plant.
    let cfg = transport::config(&pfx, None).unwrap();
    let (node, _) = transport::open_node("fake-plant", &cfg).unwrap();
    let services = Services::open(&node, transport::Names::new(&pfx).unwrap()).unwrap();
    let ports = PlantPorts::open(&services).unwrap();
    while !services.controller_attached() {
        assert!(Instant::now() < deadline, "controller never attached");
        std::thread::sleep(Duration::from_millis(10));
    }
    ports.state.update_connections().unwrap();
    let plant_id = 0x5eed_u64 | 1;
    let exchange = |s: &StateSample| {
        let mut s = *s;
        s.send_ns = reach_ipc::clock::now_ns();
        publish(&ports.state, s).unwrap();
        ports.state_notifier.notify().unwrap();
        let end = Instant::now() + Duration::from_secs(5);
        loop {
            if let (Some(t), _) = receive_newest(&ports.torque).unwrap()
                && t.seq == s.seq
                && t.plant_id == plant_id
            {
                return t;
            }
            assert!(Instant::now() < end, "no torque for seq {}", s.seq);
            std::thread::sleep(Duration::from_micros(200));
        }
    };
    let mut seq = 0;
    let mut next = |tip| {
        seq += 1;
        valid(seq, plant_id, tip)
    };
    // Valid states first (the last valid q defines the safe torque).
    let mut last = next([0.40, 0.0, -0.2]);
    for _ in 0..20 {
        last = next([0.40, 0.0, -0.2]);
        let t = exchange(&last);
        assert_eq!(t.flags & torque_flags::SAFE_TORQUE, 0);
        assert!(t.tau.iter().all(|x| x.is_finite()));
    }
    let mut refused = 0;
    for (name, bad) in corruptions(&last) {
        let mut b = bad;
        b.seq = next([0.40, 0.0, -0.2]).seq;
        let t = exchange(&b);
        assert_ne!(t.flags & torque_flags::SAFE_TORQUE, 0, "{name}: {t:?}");
        assert_eq!(t.tau, safe_torque_at(&last.q), "{name}");
        refused += 1;
        // A valid state in between: served normally again.
        let ok = next([0.40, 0.0, -0.2]);
        let t = exchange(&ok);
        assert_eq!(t.flags & torque_flags::SAFE_TORQUE, 0, "after {name}");
        last = ok;
    }
    drop(ports);
    drop(services);
    drop(node);
    c.signal(libc::SIGTERM);
    assert!(c.wait_until(deadline).success(), "{}", c.stderr_text());
    let s = read_json(&csum);
    assert_eq!(s["safe_torques"], refused, "{s}");
    assert_eq!(s["rejected"], refused, "{s}");
    transport::release_domain(&cfg);
    let left = leftovers(&pfx);
    assert!(left.is_empty(), "{left:?}");
}
