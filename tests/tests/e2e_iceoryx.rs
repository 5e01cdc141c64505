//! End-to-end tests of the real-time service: `reach-plant` and `reach-controller run` spawned as
//! processes on short scenarios, talking over iceoryx2 shared memory.
//!
//! Each test uses its own `--service-prefix` (so its iceoryx2 files are `iox2_<prefix>_*`), a
//! temporary directory, and a watchdog that kills every child after 60 s. The tests run one at a
//! time (a mutex) so that on a small machine they do not steal each other's CPU and cause misses.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

#[path = "faults_common.rs"]
mod common;

static SERIAL: Mutex<()> = Mutex::new(());

const WATCHDOG: Duration = Duration::from_secs(60);

/// The daemon binaries of this profile, built once per process by the helper the fault tests
/// share (`cargo build --workspace --bins --tests`: the features of `cargo test --workspace`).
fn bins() -> (PathBuf, PathBuf) {
    let (plant, ctrl, _) = common::bins();
    (plant, ctrl)
}

struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> Self {
        let p = std::env::temp_dir().join(format!("reach-e2e-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }
    fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// A child process killed on drop (the watchdog of a failing test).
struct Proc {
    child: Option<Child>,
    name: &'static str,
    stderr: PathBuf,
}

impl Proc {
    fn spawn(name: &'static str, exe: &Path, args: &[&str], dir: &TempDir) -> Proc {
        let stderr = dir.path(&format!("{name}.stderr"));
        let child = Command::new(exe)
            .args(args)
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(dir.path(&format!("{name}.stdout"))).unwrap())
            .stderr(std::fs::File::create(&stderr).unwrap())
            .spawn()
            .unwrap_or_else(|e| panic!("spawning {}: {e}", exe.display()));
        Proc {
            child: Some(child),
            name,
            stderr,
        }
    }

    fn pid(&self) -> i32 {
        self.child.as_ref().unwrap().id() as i32
    }

    fn signal(&self, sig: i32) {
        // SAFETY: plain kill(2) on our own child's pid.
        unsafe { libc::kill(self.pid(), sig) };
    }

    fn stderr_text(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }

    /// Waits for the exit (panics, after killing it, when `deadline` passes).
    fn wait_until(&mut self, deadline: Instant) -> ExitStatus {
        let child = self.child.as_mut().unwrap();
        loop {
            if let Some(st) = child.try_wait().unwrap() {
                self.child = None;
                return st;
            }
            if Instant::now() > deadline {
                let _ = child.kill();
                let _ = child.wait();
                self.child = None;
                panic!(
                    "watchdog: {} still running, killed; stderr:\n{}",
                    self.name,
                    self.stderr_text()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits until its stderr contains `text`.
    fn wait_for_text(&mut self, text: &str, deadline: Instant) {
        while !self.stderr_text().contains(text) {
            if let Some(st) = self.child.as_mut().unwrap().try_wait().unwrap() {
                panic!(
                    "{} exited ({st}) before saying {text:?}:\n{}",
                    self.name,
                    self.stderr_text()
                );
            }
            assert!(
                Instant::now() < deadline,
                "{} did not say {text:?}:\n{}",
                self.name,
                self.stderr_text()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(c) = self.child.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A short scenario at 100 Hz: a 10 ms period leaves room for the tests' deadline (9.5 ms) on a
/// busy 2-core machine. At 200 Hz with 4.5 ms, five runs in a row had misses from the first
/// samples on with three other busy threads on the two cores; at 100 Hz, with five, none did.
const SCENARIO: &str = "rate_hz = 100\nstart = [0.40, 0.00, -0.20]\nadapt = ADAPT\n\
    [[move]]\ntarget = [0.45, 0.10, -0.10]\ndamping = 450\ntimeout_s = 0.8\n\
    [[move]]\ntarget = [0.40, -0.05, -0.15]\ndamping = 850\npayload_kg = 1.0\ntimeout_s = 0.4\n";

fn scenario(dir: &TempDir, adapt: bool) -> PathBuf {
    let p = dir.path("scenario.toml");
    std::fs::write(&p, SCENARIO.replace("ADAPT", &adapt.to_string())).unwrap();
    p
}

/// A small synthetic RBF model (deterministic), so the rbf path with EBP is exercised without a
/// trained model file.
fn synthetic_model(dir: &TempDir) -> PathBuf {
    use reach_shared::model::Model;
    use reach_shared::rbf::RbfParams;
    let n = 40;
    let mut seed = 0x9e37_79b9_7f4a_7c15u64;
    let mut r = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let params = RbfParams {
        centers: (0..n * 10).map(|_| r()).collect(),
        weights: (0..n * 3).map(|_| r()).collect(),
        bias: [0.0; 3],
        gamma: 0.3,
        input_mean: [0.0, -0.5, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 650.0],
        input_scale: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.1, 0.1, 0.1, 200.0],
        output_mean: [0.0, 0.0, 0.0],
        output_scale: [1.0, 1.0, 1.0],
        frame: Default::default(),
        yaw_scale: None,
    };
    let p = dir.path("synthetic.safetensors");
    Model {
        params,
        metadata: Default::default(),
    }
    .save(&p)
    .unwrap();
    p
}

/// Entries named `iox2_<prefix>_*` in /dev/shm and (recursively) under /tmp/iceoryx2.
fn leftovers(prefix: &str) -> Vec<String> {
    let fp = format!("iox2_{prefix}_");
    let mut out = Vec::new();
    fn walk(dir: &Path, fp: &str, out: &mut Vec<String>, depth: u32) {
        let Ok(rd) = std::fs::read_dir(dir) else {
            return;
        };
        for e in rd.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with(fp) {
                out.push(e.path().display().to_string());
            }
            if depth > 0 && e.file_type().is_ok_and(|t| t.is_dir()) {
                walk(&e.path(), fp, out, depth - 1);
            }
        }
    }
    walk(Path::new("/dev/shm"), &fp, &mut out, 0);
    walk(Path::new("/tmp/iceoryx2"), &fp, &mut out, 4);
    out
}

fn prefix(tag: &str) -> String {
    format!("e2e{}{tag}", std::process::id())
}

fn read_json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

struct RunOutcome {
    plant_log: PathBuf,
    plant_summary: serde_json::Value,
    controller_summary: serde_json::Value,
}

/// One plant + controller run to the end of the scenario.
fn run_pair(dir: &TempDir, pfx: &str, scen: &Path, ctrl_args: &[&str], attempt: u32) -> RunOutcome {
    let (plant, ctrl) = bins();
    let deadline = Instant::now() + WATCHDOG;
    let log = dir.path(&format!("plant{attempt}.csv"));
    let psum = dir.path(&format!("plant{attempt}.json"));
    let csum = dir.path(&format!("controller{attempt}.json"));
    let mut cargs = vec![
        "run",
        "--service-prefix",
        pfx,
        "--exit-after-run",
        "--summary",
        csum.to_str().unwrap(),
    ];
    cargs.extend_from_slice(ctrl_args);
    let mut c = Proc::spawn("controller", &ctrl, &cargs, dir);
    let mut p = Proc::spawn(
        "plant",
        &plant,
        &[
            "--scenario",
            scen.to_str().unwrap(),
            "--log",
            log.to_str().unwrap(),
            "--summary",
            psum.to_str().unwrap(),
            "--service-prefix",
            pfx,
            "--wait-for-controller",
            "20",
            // 9.5 ms of the 10 ms period: the comparison needs a run without misses, and the
            // test machine may be busy with other builds.
            "--deadline-us",
            "9500",
        ],
        dir,
    );
    let pst = p.wait_until(deadline);
    assert!(pst.success(), "plant failed ({pst}):\n{}", p.stderr_text());
    let cst = c.wait_until(deadline);
    assert!(
        cst.success(),
        "controller failed ({cst}):\n{}",
        c.stderr_text()
    );
    assert!(p.stderr_text().contains("reach-plant summary"));
    assert!(c.stderr_text().contains("reach-controller summary"));
    RunOutcome {
        plant_log: log,
        plant_summary: read_json(&psum),
        controller_summary: read_json(&csum),
    }
}

fn simulate(dir: &TempDir, scen: &Path, sim_args: &[&str]) -> PathBuf {
    let (_, ctrl) = bins();
    let log = dir.path("simulate.csv");
    let mut args = vec![
        "simulate",
        "--scenario",
        scen.to_str().unwrap(),
        "--log",
        log.to_str().unwrap(),
    ];
    args.extend_from_slice(sim_args);
    let out = Command::new(&ctrl).args(&args).output().unwrap();
    assert!(
        out.status.success(),
        "simulate failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    log
}

/// The data rows of a CSV log (the lines after its header).
fn log_rows(log: &[u8]) -> usize {
    log.iter().filter(|b| **b == b'\n').count() - 1
}

/// The header and the first `rows` rows of a CSV log.
fn log_prefix(log: &[u8], rows: usize) -> &[u8] {
    let end = log
        .iter()
        .enumerate()
        .filter(|(_, b)| **b == b'\n')
        .nth(rows)
        .map_or(log.len(), |(i, _)| i + 1);
    &log[..end]
}

#[test]
fn log_prefix_keeps_the_header_and_whole_rows() {
    let log = b"t,move\n0,0\n0.005,0\n0.01,1\n";
    assert_eq!(log_prefix(log, 0), b"t,move\n");
    assert_eq!(log_prefix(log, 2), b"t,move\n0,0\n0.005,0\n");
    assert_eq!(log_prefix(log, 3), &log[..]);
    assert_eq!(log_prefix(log, 9), &log[..]);
}

/// Checks one run's plant log against the in-process log. Without a miss the whole log must be
/// equal; with misses, the rows before the first missed sample (the plant summary's
/// `first_miss_sample`) must be, since only the missed torque makes the runs part. Returns the
/// rows compared and whether that was the whole log.
fn check_log(tag: &str, got: &[u8], expected: &[u8], summary: &serde_json::Value) -> (usize, bool) {
    let misses = summary["misses"].as_u64().unwrap();
    if misses == 0 {
        assert!(
            got == expected,
            "{tag}: the plant log over iceoryx2 differs from the simulate log \
             ({} vs {} bytes)",
            got.len(),
            expected.len()
        );
        return (log_rows(expected), true);
    }
    let first = summary["first_miss_sample"]
        .as_u64()
        .unwrap_or_else(|| panic!("{tag}: {misses} misses but no first_miss_sample: {summary}"))
        as usize;
    let (g, e) = (log_prefix(got, first), log_prefix(expected, first));
    assert!(
        g == e,
        "{tag}: the plant log over iceoryx2 differs from the simulate log before the first \
         miss (sample {first}; {} vs {} bytes)",
        g.len(),
        e.len()
    );
    (first, false)
}

/// At most 5 tries for a run without a deadline miss (a miss on a loaded machine is legitimate:
/// the plant holds the last torque, so the trajectories part there). Every run's log is compared
/// up to its first miss; a run without one is compared whole and ends the test. If every run had
/// misses, the test passes only if the longest clean stretch covered at least half the log.
fn retry_bit_for_bit(
    tag: &str,
    expected: &[u8],
    mut attempt: impl FnMut(u32) -> (Vec<u8>, serde_json::Value),
) {
    let rows = log_rows(expected);
    let mut seen = Vec::new();
    for i in 0..5 {
        let (got, summary) = attempt(i);
        let (compared, whole) = check_log(tag, &got, expected, &summary);
        if whole {
            return;
        }
        seen.push((summary["misses"].as_u64().unwrap(), compared));
    }
    let best = seen.iter().map(|s| s.1).max().unwrap_or(0);
    assert!(
        2 * best >= rows,
        "{tag}: every run had deadline misses ((misses, clean rows before the first): {seen:?} \
         of {rows} rows); cannot compare bit for bit"
    );
    eprintln!(
        "{tag}: every run had deadline misses ({seen:?}); equal up to the first miss, at most \
         {best} of {rows} rows"
    );
}

/// The pair against `simulate` on the same scenario, bit for bit (see [`retry_bit_for_bit`]).
fn bit_for_bit(tag: &str, adapt: bool, ctrl_args: &[&str], sim_args: &[&str]) {
    let dir = TempDir::new(tag);
    let pfx = prefix(tag);
    let scen = scenario(&dir, adapt);
    let model;
    let mut cargs: Vec<&str> = ctrl_args.to_vec();
    let mut sargs: Vec<&str> = sim_args.to_vec();
    if cargs.contains(&"rbf") {
        model = synthetic_model(&dir);
        cargs.extend_from_slice(&["--model", model.to_str().unwrap()]);
        sargs.extend_from_slice(&["--model", model.to_str().unwrap()]);
    }
    let expected = std::fs::read(simulate(&dir, &scen, &sargs)).unwrap();
    retry_bit_for_bit(tag, &expected, |attempt| {
        let r = run_pair(&dir, &pfx, &scen, &cargs, attempt);
        assert_eq!(r.plant_summary["dropped_rows"].as_u64(), Some(0));
        assert!(r.controller_summary["samples"].as_u64().unwrap() > 0);
        if adapt {
            assert!(
                r.controller_summary["ebp_steps"].as_u64().unwrap() > 0,
                "the rbf run must adapt: {}",
                r.controller_summary
            );
        }
        let left = leftovers(&pfx);
        assert!(left.is_empty(), "left after a clean stop: {left:?}");
        (std::fs::read(&r.plant_log).unwrap(), r.plant_summary)
    });
}

#[test]
fn e2e_teacher_log_equals_simulate_bit_for_bit() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    bit_for_bit(
        "teacher",
        false,
        &["--controller", "teacher"],
        &["--controller", "teacher"],
    );
}

#[test]
fn e2e_teacher_event_wait_with_sensor_noise_bit_for_bit() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // The plant draws the noise; the controller must see the same states as in simulate.
    let dir = TempDir::new("noise");
    let pfx = prefix("noise");
    let scen = scenario(&dir, false);
    let expected = std::fs::read(simulate(
        &dir,
        &scen,
        &[
            "--controller",
            "teacher",
            "--sensor-noise",
            "0.5",
            "--seed",
            "7",
        ],
    ))
    .unwrap();
    let (plant, ctrl) = bins();
    retry_bit_for_bit("noise", &expected, |attempt| {
        let deadline = Instant::now() + WATCHDOG;
        let log = dir.path(&format!("p{attempt}.csv"));
        let sum = dir.path(&format!("p{attempt}.json"));
        let mut c = Proc::spawn(
            "controller",
            &ctrl,
            &[
                "run",
                "--service-prefix",
                &pfx,
                "--exit-after-run",
                "--wait",
                "event",
            ],
            &dir,
        );
        let mut p = Proc::spawn(
            "plant",
            &plant,
            &[
                "--scenario",
                scen.to_str().unwrap(),
                "--log",
                log.to_str().unwrap(),
                "--summary",
                sum.to_str().unwrap(),
                "--service-prefix",
                &pfx,
                "--wait-for-controller",
                "20",
                "--wait",
                "event",
                "--sensor-noise",
                "0.5",
                "--seed",
                "7",
                "--deadline-us",
                "9500",
            ],
            &dir,
        );
        assert!(p.wait_until(deadline).success(), "{}", p.stderr_text());
        assert!(c.wait_until(deadline).success(), "{}", c.stderr_text());
        let left = leftovers(&pfx);
        assert!(left.is_empty(), "left after a clean stop: {left:?}");
        (std::fs::read(&log).unwrap(), read_json(&sum))
    });
}

#[test]
fn e2e_rbf_adapting_log_equals_simulate_bit_for_bit() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // EBP after each torque: the daemon must run compute/send/adapt in simulate's order.
    bit_for_bit(
        "rbf",
        true,
        &["--controller", "rbf"],
        &["--controller", "rbf"],
    );
}

#[test]
fn e2e_rbf_f32_adapting_log_equals_simulate_bit_for_bit() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // `--precision f32` on both sides: the daemon's f32 kernel gives simulate's bits too.
    bit_for_bit(
        "rbf32",
        true,
        &["--controller", "rbf", "--precision", "f32"],
        &["--controller", "rbf", "--precision", "f32"],
    );
}

#[test]
fn e2e_second_controller_is_refused() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = TempDir::new("lock");
    let pfx = prefix("lock");
    let (_, ctrl) = bins();
    let deadline = Instant::now() + WATCHDOG;
    let sum = dir.path("first.json");
    let mut first = Proc::spawn(
        "first",
        &ctrl,
        &[
            "run",
            "--service-prefix",
            &pfx,
            "--summary",
            sum.to_str().unwrap(),
        ],
        &dir,
    );
    first.wait_for_text("real-time setup", deadline);
    let mut second = Proc::spawn("second", &ctrl, &["run", "--service-prefix", &pfx], &dir);
    let st = second.wait_until(deadline);
    assert_eq!(st.code(), Some(3), "second: {}", second.stderr_text());
    assert!(
        second
            .stderr_text()
            .contains("another controller is already running"),
        "{}",
        second.stderr_text()
    );
    // The first one is unaffected and stops cleanly on SIGTERM.
    first.signal(libc::SIGTERM);
    let st = first.wait_until(deadline);
    assert!(st.success(), "first: {st}\n{}", first.stderr_text());
    assert_eq!(read_json(&sum)["stopped_by"], "SIGTERM");
    let left = leftovers(&pfx);
    assert!(left.is_empty(), "left after a clean stop: {left:?}");
}

#[test]
fn e2e_killed_controller_safe_hold_then_dead_node_cleanup() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = TempDir::new("hold");
    let pfx = prefix("hold");
    let scen = scenario(&dir, false);
    let (plant, ctrl) = bins();
    let deadline = Instant::now() + WATCHDOG;
    let log = dir.path("hold.csv");
    let sum = dir.path("hold.json");
    let mut c = Proc::spawn(
        "controller",
        &ctrl,
        &["run", "--service-prefix", &pfx],
        &dir,
    );
    let mut p = Proc::spawn(
        "plant",
        &plant,
        &[
            "--scenario",
            scen.to_str().unwrap(),
            "--log",
            log.to_str().unwrap(),
            "--summary",
            sum.to_str().unwrap(),
            "--service-prefix",
            &pfx,
            "--wait-for-controller",
            "20",
        ],
        &dir,
    );
    c.wait_for_text("attached", deadline);
    std::thread::sleep(Duration::from_millis(300));
    c.signal(libc::SIGKILL); // dies without cleaning up: a dead node with the torque publisher
    let _ = c.wait_until(deadline);
    let st = p.wait_until(deadline);
    assert!(st.success(), "plant: {st}\n{}", p.stderr_text());
    let s = read_json(&sum);
    assert!(s["safe_holds"].as_u64().unwrap() >= 1, "{s}");
    assert!(s["misses"].as_u64().unwrap() > 2, "{s}");
    assert!(p.stderr_text().contains("safe hold"));
    let rows = reach_shared::log::read_file(&log).unwrap();
    assert_eq!(rows.len() as u64, s["samples"].as_u64().unwrap());
    assert!(rows.iter().all(|r| r.q.iter().all(|q| q.is_finite())));
    // The arm is held: the last rows barely move.
    let last = rows.last().unwrap();
    assert!(last.qd.iter().all(|v| v.abs() < 0.5), "{last:?}");
    // The first miss is reported; its row applies the torque held from the row before (the
    // miss policy holds the last torque for the first silent periods; a miss at sample 0, which
    // a busy machine can cause, holds the start's gravity compensation instead).
    let first = s["first_miss_sample"].as_u64().expect("first_miss_sample") as usize;
    assert!(first < rows.len(), "{s}");
    if first > 0 {
        assert_eq!(rows[first].tau, rows[first - 1].tau, "{s}");
    }
    // Up to that miss the run is the in-process one (the teacher, as `run` defaults to).
    let expected = std::fs::read(simulate(&dir, &scen, &["--controller", "teacher"])).unwrap();
    let got = std::fs::read(&log).unwrap();
    assert_eq!(check_log("hold", &got, &expected, &s), (first, false));

    // A new pair on the same prefix works: the dead controller's node (and its single torque
    // publisher slot) is cleaned at start-up.
    let r = run_pair(&dir, &pfx, &scen, &[], 9);
    assert!(r.controller_summary["samples"].as_u64().unwrap() > 0);
    let left = leftovers(&pfx);
    assert!(left.is_empty(), "left after a clean stop: {left:?}");
}

#[test]
fn e2e_sigterm_flushes_the_plant_log() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = TempDir::new("term");
    let pfx = prefix("term");
    let scen = scenario(&dir, false);
    let (plant, ctrl) = bins();
    let deadline = Instant::now() + WATCHDOG;
    let log = dir.path("term.csv");
    let sum = dir.path("term.json");
    let mut c = Proc::spawn(
        "controller",
        &ctrl,
        &["run", "--service-prefix", &pfx, "--exit-after-run"],
        &dir,
    );
    let mut p = Proc::spawn(
        "plant",
        &plant,
        &[
            "--scenario",
            scen.to_str().unwrap(),
            "--log",
            log.to_str().unwrap(),
            "--summary",
            sum.to_str().unwrap(),
            "--service-prefix",
            &pfx,
            "--wait-for-controller",
            "20",
        ],
        &dir,
    );
    p.wait_for_text("starting", deadline);
    std::thread::sleep(Duration::from_millis(300));
    p.signal(libc::SIGINT);
    assert!(p.wait_until(deadline).success(), "{}", p.stderr_text());
    // The plant's LAST sample tells the controller the run ended.
    assert!(c.wait_until(deadline).success(), "{}", c.stderr_text());
    let s = read_json(&sum);
    assert_eq!(s["stopped_by"], "SIGINT");
    let rows = reach_shared::log::read_file(&log).unwrap();
    assert!(!rows.is_empty());
    assert_eq!(rows.len() as u64, s["samples"].as_u64().unwrap());
    assert!(leftovers(&pfx).is_empty());
}
