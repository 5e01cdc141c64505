//! A controller that loses the arm (answers every state on time, but with a constant torque, as
//! a network far from its data does): the plant's speed monitor starts the protective stop,
//! marks its states PROTECTIVE_STOP, brakes the arm whatever the controller says, hands it back
//! once it rests, and nothing becomes NaN; the log stays complete. A controller that answers
//! with no torque at all lets the arm swing slowly (below the speed limit): the track monitor
//! stops that one.

#[path = "faults_common.rs"]
mod common;

use std::time::{Duration, Instant};

use common::*;
use reach_shared::log::LogRow;

const RATE: f64 = 200.0;
const SCEN: &str = "rate_hz = 200\nstart = [0.40, 0.00, -0.20]\n\
    [[move]]\ntarget = [0.45, 0.25, 0.10]\ndamping = 650\ntimeout_s = 12.0\n";

/// What a plant run against a fake controller that always answers `tau` left behind.
struct LostRun {
    summary: serde_json::Value,
    stderr: String,
    rows: Vec<LogRow>,
    flagged: u64,
    answered: u64,
}

fn run_lost(name: &str, tau: [f64; 3], scen: &str) -> LostRun {
    use reach_shared::msg::{PROTOCOL_VERSION, TorqueSample, state_flags};
    let _g = serial();
    let dir = TempDir::new(name);
    let pfx = prefix(name);
    let (plant, _, _) = bins();
    let deadline = Instant::now() + Duration::from_secs(120);
    let scen = dir.write("s.toml", scen);
    let (log, sum) = (dir.path("p.csv"), dir.path("p.json"));

    let fake = FakeController::open(&pfx);
    let mut args = plant_args(path_str(&scen), path_str(&log), path_str(&sum), &pfx);
    // A generous deadline: this test is about the arm, not about timing.
    args.extend(["--deadline-us", "4000"]);
    let mut p = Proc::spawn("plant", &plant, &args, &dir);
    let (mut flagged, mut answered) = (0u64, 0u64);
    while p.running() {
        assert!(Instant::now() < deadline, "plant never finished");
        let Some(st) = fake.poll() else {
            continue;
        };
        if st.flags & state_flags::LAST != 0 {
            break;
        }
        if st.flags & state_flags::PROTECTIVE_STOP != 0 {
            flagged += 1;
        }
        let t = TorqueSample {
            seq: st.seq,
            plant_id: st.plant_id,
            controller_id: 7,
            tau,
            send_ns: reach_ipc::clock::now_ns(),
            version: PROTOCOL_VERSION,
            ..TorqueSample::ZERO
        };
        fake.answer(t);
        answered += 1;
    }
    let st = p.wait_until(deadline);
    assert!(st.success(), "plant: {st}\n{}", p.stderr_text());
    let summary = read_json(&sum);
    let rows = read_log_checked(&log, RATE);
    assert_eq!(
        rows.len() as u64,
        summary["samples"].as_u64().unwrap(),
        "{summary}"
    );
    for r in &rows {
        let all = r.q.iter().chain(&r.qd).chain(&r.tau).chain(&r.tip);
        assert!(all.clone().all(|x| x.is_finite()), "NaN/Inf in {r:?}");
    }
    fake.close();
    let left = leftovers(&pfx);
    assert!(left.is_empty(), "{left:?}");
    LostRun {
        summary,
        stderr: p.stderr_text(),
        rows,
        flagged,
        answered,
    }
}

#[test]
fn faults_lost_arm_is_stopped_by_the_plant() {
    let lost = [30.0, -60.0, 40.0];
    let r = run_lost("lostarm", lost, SCEN);
    let sm = &r.summary;
    assert!(r.answered > 1000, "{}", r.answered);
    let stops = sm["protective_stops"].as_u64().unwrap();
    assert!(stops >= 1, "{sm}");
    assert!(r.flagged > 0, "no state carried PROTECTIVE_STOP");
    assert!(r.stderr.contains("protective stop"), "{}", r.stderr);
    // The summary marks the move lost, as the in-process loop does.
    assert_eq!(sm["moves"][0]["lost"].as_bool(), Some(true), "{sm}");
    assert_eq!(sm["stops_unrecorded"].as_u64(), Some(0), "{sm}");
    let mut max_qd = 0.0f64;
    let mut braked = 0;
    for row in &r.rows {
        max_qd = row.qd.iter().fold(max_qd, |m, v| m.max(v.abs()));
        if row.tau != lost {
            braked += 1;
        }
    }
    // At 200 Hz the brake catches the arm a period or two after it passes 20 rad/s.
    assert!(max_qd < 60.0, "max |q̇| {max_qd}");
    assert!(braked as u64 >= sm["protective_stop_periods"].as_u64().unwrap() / 2);
}

#[test]
fn faults_slow_lost_arm_is_stopped_by_the_track_monitor() {
    use reach_shared::hold::segment_distance_sq;
    // No torque: the arm falls and swings below 20 rad/s, so only the track monitor sees it.
    let scen = SCEN.replace("timeout_s = 12.0", "timeout_s = 4.0");
    let r = run_lost("slowlost", [0.0; 3], &scen);
    let sm = &r.summary;
    let track = sm["track_stops"].as_u64().unwrap();
    assert!(track >= 1, "{sm}");
    assert_eq!(sm["track_limit_m"].as_f64(), Some(0.5), "{sm}");
    assert!(r.flagged > 0, "no state carried PROTECTIVE_STOP");
    assert!(r.stderr.contains("off move 0's line"), "{}", r.stderr);
    assert_eq!(sm["moves"][0]["lost"].as_bool(), Some(true), "{sm}");
    assert_eq!(sm["moves"][0]["off_track"].as_bool(), Some(true), "{sm}");
    assert!(
        r.stderr.contains("lost (protective stop: off track)"),
        "{}",
        r.stderr
    );
    // The stop caught it near the limit: within 0.5 s of passing 0.5 m off the segment, the
    // tip got no farther than 0.65 m (the brake, critically damped at 10 rad/s, stops a tip
    // moving at v within about v / (e·10 rad/s): 0.1 m from the 3 m/s of the fall; 0.603 m
    // measured at this test's 200 Hz, 0.546 m in-process at 1 kHz).
    let (a, b) = (
        glam::DVec3::from_array(r.rows[0].tip),
        glam::DVec3::from_array(r.rows[0].target),
    );
    let off: Vec<f64> = r
        .rows
        .iter()
        .map(|row| segment_distance_sq(glam::DVec3::from_array(row.tip), a, b).sqrt())
        .collect();
    let trip = off
        .iter()
        .position(|&d| d > 0.5)
        .expect("the arm left its line");
    let worst = off[trip..(trip + 100).min(off.len())]
        .iter()
        .fold(0.0f64, |m, &d| m.max(d));
    assert!(worst < 0.65, "{worst} m");
}
