//! Crash faults of the real-time service (the daemons spawned as processes, teacher controller,
//! 200 Hz so that a busy 2-core CI machine does not add misses of its own):
//!
//! - kill -9 of the controller mid-move: the plant holds the last torque for `--hold-after` (2)
//!   missed periods, brakes from the third, writes no NaN and keeps logging; a controller
//!   restarted at once attaches and the arm is under control again within 1 s;
//! - kill -9 of the plant: the controller notices, stays up and serves a new plant on the same
//!   prefix (which removes the dead plant's node first);
//! - kill -9 of both: their iceoryx2 files stay behind and are cleaned at the next start; after
//!   a clean stop nothing is left.
//!
//! A second controller while one runs (refused, exit 3, clear message) and the SIGKILLed
//! controller followed by a new pair are `e2e_iceoryx.rs`.

#[path = "faults_common.rs"]
mod common;

use std::time::{Duration, Instant};

use common::*;

const RATE: f64 = 200.0;

/// Two slow moves (C = 850: rise 1.8 s), 10 s at most.
const LONG: &str = "rate_hz = 200\nstart = [0.40, 0.00, -0.20]\nadapt = false\n\
    [[move]]\ntarget = [0.45, 0.25, 0.10]\ndamping = 850\ntimeout_s = 6.0\n\
    [[move]]\ntarget = [0.35, -0.10, -0.20]\ndamping = 450\ntimeout_s = 4.0\n";

/// About 1.2 s.
const SHORT: &str = "rate_hz = 200\nstart = [0.40, 0.00, -0.20]\nadapt = false\n\
    [[move]]\ntarget = [0.45, 0.10, -0.10]\ndamping = 450\ntimeout_s = 0.8\n\
    [[move]]\ntarget = [0.40, -0.05, -0.15]\ndamping = 850\npayload_kg = 1.0\ntimeout_s = 0.4\n";

#[test]
fn fault_controller_kill9_mid_move_plant_holds_then_restarted_controller_resumes() {
    let _g = serial();
    let dir = TempDir::new("restart");
    let pfx = prefix("restart");
    let (plant, ctrl, _) = bins();
    let deadline = Instant::now() + WATCHDOG;
    let scen = dir.write("long.toml", LONG);
    let (log, sum, csum) = (dir.path("p.csv"), dir.path("p.json"), dir.path("c2.json"));
    let mut c1 = Proc::spawn(
        "controller1",
        &ctrl,
        &["run", "--service-prefix", &pfx],
        &dir,
    );
    let mut p = Proc::spawn(
        "plant",
        &plant,
        &plant_args(path_str(&scen), path_str(&log), path_str(&sum), &pfx),
        &dir,
    );
    c1.wait_for_text("attached", deadline);
    std::thread::sleep(Duration::from_millis(700)); // mid-move: the tip moves at ~0.2 m/s
    let killed = Instant::now();
    c1.kill9();
    // Stay dead for 30 periods (150 ms at 200 Hz) so that the plant must notice and hold: a
    // restart within 2 periods would (correctly) never trigger the hold.
    std::thread::sleep(Duration::from_millis(150));
    let mut c2 = Proc::spawn(
        "controller2",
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
    let restart_delay = killed.elapsed().as_secs_f64();
    c2.wait_for_text("attached", deadline);
    let attached_after = c2.spawned.elapsed().as_secs_f64();
    assert!(p.wait_until(deadline).success(), "{}", p.stderr_text());
    assert!(c2.wait_until(deadline).success(), "{}", c2.stderr_text());
    // The dead controller's node (and its single torque publisher slot) was removed: else the
    // restarted controller would have been refused with exit 3. Who removed it (the restarted
    // controller's start-up cleanup or iceoryx2 when a port met the dead peer) does not matter.

    let sm = read_json(&sum);
    let rows = read_log_checked(&log, RATE);
    assert_eq!(rows.len() as u64, sm["samples"].as_u64().unwrap(), "{sm}");
    assert_eq!(sm["dropped_rows"], 0);
    for r in &rows {
        let all = r.q.iter().chain(&r.qd).chain(&r.tau).chain(&r.tip);
        assert!(all.clone().all(|x| x.is_finite()), "NaN/Inf in {r:?}");
    }
    assert!(sm["safe_holds"].as_u64().unwrap() >= 1, "{sm}");
    assert!(p.stderr_text().contains("safe hold released"));

    // The outage is the longest run of rows without the controller's torque.
    let src = classify(&rows);
    let (mut best, mut i) = ((0, 0), 0);
    while i < src.len() {
        if src[i] != Source::Answered {
            let j = (i..src.len())
                .find(|&j| src[j] == Source::Answered)
                .unwrap_or(src.len());
            if j - i > best.1 - best.0 {
                best = (i, j);
            }
            i = j;
        } else {
            i += 1;
        }
    }
    let (i0, i1) = best;
    assert!(i0 > 0 && src[i0 - 1] == Source::Answered);
    assert!(i1 < rows.len(), "the arm never resumed: {:?}", &src[i0..]);
    // Noticed within 2 periods: the last torque is held for 2 missed periods, the brake from the
    // third on, until the restarted controller answers.
    assert_eq!(
        &src[i0..i0 + 2],
        &[Source::Held, Source::Held],
        "rows {i0}..: {:?}",
        &src[i0..(i0 + 6).min(i1)]
    );
    assert!(
        src[i0 + 2..i1].iter().all(|s| *s == Source::Brake),
        "{:?}",
        &src[i0..i1]
    );
    // Held safely: the brake stops the arm within centimetres.
    let moved = rows[i0..i1]
        .iter()
        .map(|r| {
            let d: f64 = (0..3).map(|k| (r.tip[k] - rows[i0].tip[k]).powi(2)).sum();
            d.sqrt()
        })
        .fold(0.0, f64::max);
    assert!(moved < 0.05, "the tip moved {moved} m during the hold");
    // Resumed within 1 s of the restart (plant time runs with the wall clock).
    let outage_s = (i1 - i0) as f64 / RATE;
    assert!(
        outage_s < restart_delay + 1.0,
        "outage {outage_s} s, restart after {restart_delay} s, attached after {attached_after} s"
    );
    // And the rest of the run is under control: the last move ends at its target.
    let after = &src[i1..];
    let answered = after.iter().filter(|s| **s == Source::Answered).count();
    assert!(
        answered as f64 >= 0.95 * after.len() as f64,
        "{answered} of {}",
        after.len()
    );
    let moves = sm["moves"].as_array().unwrap();
    let last = moves.last().unwrap();
    assert!(
        last["final_error"].as_f64().unwrap() < 1e-3,
        "last move: {last}"
    );
    assert!(read_json(&csum)["samples"].as_u64().unwrap() > 0);
    let left = leftovers(&pfx);
    assert!(left.is_empty(), "left after a clean stop: {left:?}");
}

#[test]
fn fault_plant_kill9_controller_stays_up_and_serves_a_new_plant() {
    let _g = serial();
    let dir = TempDir::new("plantkill");
    let pfx = prefix("plantkill");
    let (plant, ctrl, _) = bins();
    let deadline = Instant::now() + WATCHDOG;
    let long = dir.write("long.toml", LONG);
    let short = dir.write("short.toml", SHORT);
    let csum = dir.path("c.json");
    let mut c = Proc::spawn(
        "controller",
        &ctrl,
        &[
            "run",
            "--service-prefix",
            &pfx,
            "--summary",
            path_str(&csum),
        ],
        &dir,
    );
    let (log1, sum1) = (dir.path("p1.csv"), dir.path("p1.json"));
    let mut p1 = Proc::spawn(
        "plant1",
        &plant,
        &plant_args(path_str(&long), path_str(&log1), path_str(&sum1), &pfx),
        &dir,
    );
    c.wait_for_text("attached", deadline);
    std::thread::sleep(Duration::from_millis(400));
    p1.kill9();
    // The controller notices the silence and stays up.
    c.wait_for_text("silent", deadline);
    std::thread::sleep(Duration::from_millis(300));
    assert!(c.running(), "controller died:\n{}", c.stderr_text());

    // A new plant on the same prefix: it removes the dead plant's node (else its state
    // publisher would be refused with exit 3) and the controller serves it.
    let (log2, sum2) = (dir.path("p2.csv"), dir.path("p2.json"));
    let mut p2 = Proc::spawn(
        "plant2",
        &plant,
        &plant_args(path_str(&short), path_str(&log2), path_str(&sum2), &pfx),
        &dir,
    );
    let st = p2.wait_until(deadline);
    assert!(st.success(), "plant2: {st}\n{}", p2.stderr_text());
    c.wait_for_text_n("attached", 2, deadline);
    let s2 = read_json(&sum2);
    let rows = read_log_checked(&log2, RATE);
    assert_eq!(rows.len() as u64, s2["samples"].as_u64().unwrap());
    let src = classify(&rows);
    let answered = src.iter().filter(|s| **s == Source::Answered).count();
    assert!(
        answered as f64 >= 0.95 * rows.len() as f64,
        "the new plant was not served: {answered} of {} rows answered; {s2}",
        rows.len()
    );
    assert!(s2["misses"].as_u64().unwrap() <= 5, "{s2}");

    c.signal(libc::SIGTERM);
    assert!(c.wait_until(deadline).success(), "{}", c.stderr_text());
    let cs = read_json(&csum);
    assert_eq!(cs["plant_runs"], 2, "{cs}");
    assert_eq!(cs["stopped_by"], "SIGTERM");
    let left = leftovers(&pfx);
    assert!(left.is_empty(), "left after a clean stop: {left:?}");
}

#[test]
fn fault_iceoryx_files_of_killed_daemons_are_cleaned_at_next_start() {
    let _g = serial();
    let dir = TempDir::new("leftover");
    let pfx = prefix("leftover");
    let (plant, ctrl, _) = bins();
    let deadline = Instant::now() + WATCHDOG;
    let long = dir.write("long.toml", LONG);
    let short = dir.write("short.toml", SHORT);
    let mut c = Proc::spawn(
        "controller1",
        &ctrl,
        &["run", "--service-prefix", &pfx],
        &dir,
    );
    let (log1, sum1) = (dir.path("p1.csv"), dir.path("p1.json"));
    let mut p = Proc::spawn(
        "plant1",
        &plant,
        &plant_args(path_str(&long), path_str(&log1), path_str(&sum1), &pfx),
        &dir,
    );
    c.wait_for_text("attached", deadline);
    std::thread::sleep(Duration::from_millis(300));
    p.kill9();
    c.kill9();
    let before = leftovers(&pfx);
    assert!(
        !before.is_empty(),
        "SIGKILLed daemons left nothing: the test is void"
    );

    // The next start cleans both dead nodes and runs normally.
    let (log2, sum2, csum) = (dir.path("p2.csv"), dir.path("p2.json"), dir.path("c2.json"));
    let mut c2 = Proc::spawn(
        "controller2",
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
    c2.wait_for_text("start-up cleanup", deadline);
    let mut p2 = Proc::spawn(
        "plant2",
        &plant,
        &plant_args(path_str(&short), path_str(&log2), path_str(&sum2), &pfx),
        &dir,
    );
    assert!(p2.wait_until(deadline).success(), "{}", p2.stderr_text());
    assert!(c2.wait_until(deadline).success(), "{}", c2.stderr_text());
    let s2 = read_json(&sum2);
    assert!(s2["samples"].as_u64().unwrap() > 100, "{s2}");
    assert!(read_json(&csum)["samples"].as_u64().unwrap() > 100);
    let left = leftovers(&pfx);
    assert!(
        left.is_empty(),
        "left after a clean stop (before the restart: {before:?}): {left:?}"
    );
}
