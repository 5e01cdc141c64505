//! Nothing written before is lost: on every exit path the plant's log is complete (the last line
//! whole, one row per sample, t = k / rate, as many rows as the summary counts) and both
//! summaries are written. Paths: end of scenario, SIGTERM to the plant, SIGTERM to the controller
//! (the plant holds and finishes), the controller's idle timeout, and bad torques after start
//! (NaN, Inf, absurd, another plant's) from a fake controller, which the plant must not apply.
//! SIGINT is `e2e_iceoryx.rs::e2e_sigterm_flushes_the_plant_log`.

#[path = "faults_common.rs"]
mod common;

use std::time::{Duration, Instant};

use common::*;

const RATE: f64 = 200.0;
const SCEN: &str = "rate_hz = 200\nstart = [0.40, 0.00, -0.20]\n\
    [[move]]\ntarget = [0.45, 0.25, 0.10]\ndamping = 850\ntimeout_s = 2.0\n\
    [[move]]\ntarget = [0.35, -0.10, -0.20]\ndamping = 450\ntimeout_s = 1.0\n";

/// The log is complete and agrees with the summary.
fn check_complete(
    log: &std::path::Path,
    sum: &serde_json::Value,
) -> Vec<reach_shared::log::LogRow> {
    let rows = read_log_checked(log, RATE);
    assert!(!rows.is_empty());
    assert_eq!(rows.len() as u64, sum["samples"].as_u64().unwrap(), "{sum}");
    assert_eq!(
        rows.len() as u64,
        sum["log_rows"].as_u64().unwrap(),
        "{sum}"
    );
    assert_eq!(sum["dropped_rows"], 0);
    for r in &rows {
        let all = r.q.iter().chain(&r.qd).chain(&r.tau).chain(&r.tip);
        assert!(all.clone().all(|x| x.is_finite()), "NaN/Inf in {r:?}");
    }
    rows
}

#[test]
fn badinput_logs_and_summaries_are_complete_on_every_exit_path() {
    let _g = serial();
    let dir = TempDir::new("flush");
    let (plant, ctrl, _) = bins();
    let scen = dir.write("s.toml", SCEN);
    for path in ["end", "plant-sigterm", "controller-sigterm"] {
        let pfx = prefix(&path.replace('-', ""));
        let deadline = Instant::now() + WATCHDOG;
        let (log, sum, csum) = (
            dir.path(&format!("{path}.csv")),
            dir.path(&format!("{path}.json")),
            dir.path(&format!("{path}-c.json")),
        );
        let mut c = Proc::spawn(
            &format!("{path}-controller"),
            &ctrl,
            &[
                "run",
                "--service-prefix",
                &pfx,
                "--exit-after-run",
                "--summary",
                path_str(&csum),
            ],
            &dir,
        );
        let mut p = Proc::spawn(
            &format!("{path}-plant"),
            &plant,
            &plant_args(path_str(&scen), path_str(&log), path_str(&sum), &pfx),
            &dir,
        );
        c.wait_for_text("attached", deadline);
        std::thread::sleep(Duration::from_millis(500));
        match path {
            "plant-sigterm" => p.signal(libc::SIGTERM),
            "controller-sigterm" => c.signal(libc::SIGTERM),
            _ => {}
        }
        let pst = p.wait_until(deadline);
        assert!(pst.success(), "{path}: plant {pst}\n{}", p.stderr_text());
        let cst = c.wait_until(deadline);
        assert!(
            cst.success(),
            "{path}: controller {cst}\n{}",
            c.stderr_text()
        );
        let sm = read_json(&sum);
        let cs = read_json(&csum);
        let rows = check_complete(&log, &sm);
        match path {
            "end" => {
                assert_eq!(sm["stopped_by"], "end of scenario");
                assert_eq!(cs["stopped_by"], "end of the plant's run");
            }
            "plant-sigterm" => {
                assert_eq!(sm["stopped_by"], "SIGTERM");
                assert_eq!(cs["stopped_by"], "end of the plant's run");
                assert!((rows.len() as f64) < 2.5 * RATE, "{} rows", rows.len());
            }
            _ => {
                assert_eq!(sm["stopped_by"], "end of scenario");
                assert_eq!(cs["stopped_by"], "SIGTERM");
                assert!(sm["safe_holds"].as_u64().unwrap() >= 1, "{sm}");
            }
        }
        assert!(cs["samples"].as_u64().unwrap() > 0, "{cs}");
        let left = leftovers(&pfx);
        assert!(left.is_empty(), "{path}: {left:?}");
    }

    // The controller's idle timeout writes its summary too.
    let pfx = prefix("idle");
    let csum = dir.path("idle.json");
    let o = output(
        &ctrl,
        &[
            "run",
            "--service-prefix",
            &pfx,
            "--max-idle",
            "0.3",
            "--summary",
            path_str(&csum),
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(read_json(&csum)["stopped_by"], "idle timeout");
    assert!(leftovers(&pfx).is_empty());
}

#[test]
fn badinput_plant_does_not_apply_bad_torques() {
    use reach_shared::msg::{PROTOCOL_VERSION, TorqueSample};
    let _g = serial();
    let dir = TempDir::new("badtorque");
    let pfx = prefix("badtorque");
    let (plant, _, _) = bins();
    let deadline = Instant::now() + WATCHDOG;
    let scen = dir.write("s.toml", SCEN);
    let (log, sum) = (dir.path("p.csv"), dir.path("p.json"));

    // This test is the controller: it answers every state, but with bad torques in turns.
    let fake = FakeController::open(&pfx);
    let mut p = Proc::spawn(
        "plant",
        &plant,
        &plant_args(path_str(&scen), path_str(&log), path_str(&sum), &pfx),
        &dir,
    );
    let mut teacher = reach_shared::control::Controller::teacher();
    let (mut answered, mut bad) = (0u64, 0u64);
    while p.running() {
        assert!(Instant::now() < deadline, "plant never finished");
        let Some(st) = fake.poll() else {
            continue;
        };
        if st.flags & reach_shared::msg::state_flags::LAST != 0 {
            break;
        }
        let good = teacher.compute(&st).tau;
        let k = st.seq % 40;
        let (tau, plant_id) = match k {
            10 => ([f64::NAN, good[1], good[2]], st.plant_id),
            20 => ([good[0], f64::INFINITY, good[2]], st.plant_id),
            25 => ([good[0], good[1], f64::NEG_INFINITY], st.plant_id),
            30 => ([1e300, -1e300, good[2]], st.plant_id),
            35 => (good, st.plant_id ^ 0xff),
            38 => (good, st.plant_id),
            _ => (good, st.plant_id),
        };
        if !matches!(k, 10 | 20 | 25 | 35 | 38) {
            answered += 1;
        } else {
            bad += 1;
        }
        let t = TorqueSample {
            seq: st.seq,
            plant_id,
            controller_id: 7,
            tau,
            send_ns: reach_ipc::clock::now_ns(),
            // The controller's "I refused this state" answer: not to be applied.
            flags: if k == 38 {
                reach_shared::msg::torque_flags::SAFE_TORQUE
            } else {
                0
            },
            version: PROTOCOL_VERSION,
            ..TorqueSample::ZERO
        };
        fake.answer(t);
    }
    let st = p.wait_until(deadline);
    assert!(st.success(), "plant: {st}\n{}", p.stderr_text());
    let sm = read_json(&sum);
    let rows = check_complete(&log, &sm);
    // Every non-finite or foreign torque was refused: a miss, not applied.
    assert!(answered > 0);
    assert!(
        sm["misses"].as_u64().unwrap() >= bad,
        "{bad} bad torques, {sm}"
    );
    assert!(sm["safe_torques"].as_u64().unwrap() > 0, "{sm}");
    // An absurd but finite torque is clipped to ±80 Nm.
    assert!(rows.iter().all(|r| r.tau.iter().all(|t| t.abs() <= 80.0)));
    fake.close();
    let left = leftovers(&pfx);
    assert!(left.is_empty(), "{left:?}");
}
