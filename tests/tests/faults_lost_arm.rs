//! A controller that loses the arm (answers every state on time, but with a constant torque, as
//! a network far from its data does): the plant's speed monitor starts the protective stop,
//! marks its states PROTECTIVE_STOP, brakes the arm whatever the controller says, hands it back
//! once it rests, and nothing becomes NaN; the log stays complete.

#[path = "faults_common.rs"]
mod common;

use std::time::{Duration, Instant};

use common::*;

const RATE: f64 = 200.0;
const SCEN: &str = "rate_hz = 200\nstart = [0.40, 0.00, -0.20]\n\
    [[move]]\ntarget = [0.45, 0.25, 0.10]\ndamping = 650\ntimeout_s = 12.0\n";

#[test]
fn faults_lost_arm_is_stopped_by_the_plant() {
    use reach_shared::msg::{PROTOCOL_VERSION, TorqueSample, state_flags};
    let _g = serial();
    let dir = TempDir::new("lostarm");
    let pfx = prefix("lostarm");
    let (plant, _, _) = bins();
    let deadline = Instant::now() + Duration::from_secs(120);
    let scen = dir.write("s.toml", SCEN);
    let (log, sum) = (dir.path("p.csv"), dir.path("p.json"));

    let fake = FakeController::open(&pfx);
    let mut args = plant_args(path_str(&scen), path_str(&log), path_str(&sum), &pfx);
    // A generous deadline: this test is about the arm, not about timing.
    args.extend(["--deadline-us", "4000"]);
    let mut p = Proc::spawn("plant", &plant, &args, &dir);
    let lost = [30.0, -60.0, 40.0];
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
            tau: lost,
            send_ns: reach_ipc::clock::now_ns(),
            version: PROTOCOL_VERSION,
            ..TorqueSample::ZERO
        };
        fake.answer(t);
        answered += 1;
    }
    let st = p.wait_until(deadline);
    assert!(st.success(), "plant: {st}\n{}", p.stderr_text());
    let sm = read_json(&sum);
    let rows = read_log_checked(&log, RATE);
    assert_eq!(rows.len() as u64, sm["samples"].as_u64().unwrap(), "{sm}");
    assert!(answered > 1000, "{answered}");
    let stops = sm["protective_stops"].as_u64().unwrap();
    assert!(stops >= 1, "{sm}");
    assert!(flagged > 0, "no state carried PROTECTIVE_STOP");
    assert!(
        p.stderr_text().contains("protective stop"),
        "{}",
        p.stderr_text()
    );
    let mut max_qd = 0.0f64;
    let mut braked = 0;
    for r in &rows {
        let all = r.q.iter().chain(&r.qd).chain(&r.tau).chain(&r.tip);
        assert!(all.clone().all(|x| x.is_finite()), "NaN/Inf in {r:?}");
        max_qd = r.qd.iter().fold(max_qd, |m, v| m.max(v.abs()));
        if r.tau != lost {
            braked += 1;
        }
    }
    // At 200 Hz the brake catches the arm a period or two after it passes 20 rad/s.
    assert!(max_qd < 60.0, "max |q̇| {max_qd}");
    assert!(braked as u64 >= sm["protective_stop_periods"].as_u64().unwrap() / 2);
    fake.close();
    let left = leftovers(&pfx);
    assert!(left.is_empty(), "{left:?}");
}
