//! Helpers shared by the fault and bad-input tests (`#[path]`-included by each of them; compiled
//! on its own it is an empty test crate).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::sync::{Mutex, Once};
use std::time::{Duration, Instant};

/// Tests of one binary run one at a time: on a 2-core machine parallel daemons steal each
/// other's CPU and miss deadlines.
pub static SERIAL: Mutex<()> = Mutex::new(());
static BUILD: Once = Once::new();

pub const WATCHDOG: Duration = Duration::from_secs(90);

pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// target/<profile>/ of this test executable (target/<profile>/deps/<test>-*).
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    exe.parent()
        .and_then(Path::parent)
        .expect("target/<profile>/deps/<test>")
        .to_path_buf()
}

pub fn workspace_root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

/// (reach-plant, reach-controller, reach-bench) of this profile, built once per test process.
pub fn bins() -> (PathBuf, PathBuf, PathBuf) {
    let dir = bin_dir();
    BUILD.call_once(|| {
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = Command::new(cargo);
        // The workspace's binaries with the packages, targets and so the features of `cargo test
        // --workspace`, so every dependency that command built is reused: a `-p` subset resolves
        // other features and rebuilt dozens of crates (minutes on the 2-core CI machine).
        cmd.args(["build", "-q", "--workspace", "--bins", "--tests"]);
        if dir.file_name().is_some_and(|n| n == "release") {
            cmd.arg("--release");
        }
        cmd.current_dir(workspace_root());
        let st = cmd.status().expect("running cargo build");
        assert!(st.success(), "cargo build of the binaries failed");
    });
    let b = |n: &str| {
        let p = dir.join(n);
        assert!(p.exists(), "{} missing", p.display());
        p
    };
    (b("reach-plant"), b("reach-controller"), b("reach-bench"))
}

pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> Self {
        let p = std::env::temp_dir().join(format!("reach-faults-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }
    pub fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
    pub fn write(&self, name: &str, text: &str) -> PathBuf {
        let p = self.path(name);
        std::fs::write(&p, text).unwrap();
        p
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// A child process, killed on drop (the watchdog of a failing test).
pub struct Proc {
    child: Option<Child>,
    pub name: String,
    stderr: PathBuf,
    pub spawned: Instant,
}

impl Proc {
    pub fn spawn(name: &str, exe: &Path, args: &[&str], dir: &TempDir) -> Proc {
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
            name: name.to_string(),
            stderr,
            spawned: Instant::now(),
        }
    }

    pub fn pid(&self) -> i32 {
        self.child.as_ref().unwrap().id() as i32
    }

    pub fn signal(&self, sig: i32) {
        // SAFETY: plain kill(2) on our own child's pid (not reaped yet).
        unsafe { libc::kill(self.pid(), sig) };
    }

    pub fn stderr_text(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }

    /// Still running?
    pub fn running(&mut self) -> bool {
        match self.child.as_mut() {
            Some(c) => c.try_wait().unwrap().is_none(),
            None => false,
        }
    }

    /// Waits for the exit (panics, after killing it, when `deadline` passes).
    pub fn wait_until(&mut self, deadline: Instant) -> ExitStatus {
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
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// SIGKILL and reap.
    pub fn kill9(&mut self) {
        self.signal(libc::SIGKILL);
        let _ = self.child.take().unwrap().wait();
    }

    /// Waits until its stderr contains `text` `n` times.
    pub fn wait_for_text_n(&mut self, text: &str, n: usize, deadline: Instant) {
        while self.stderr_text().matches(text).count() < n {
            if let Some(st) = self.child.as_mut().unwrap().try_wait().unwrap() {
                panic!(
                    "{} exited ({st}) before saying {text:?} {n} times:\n{}",
                    self.name,
                    self.stderr_text()
                );
            }
            assert!(
                Instant::now() < deadline,
                "{} did not say {text:?} {n} times:\n{}",
                self.name,
                self.stderr_text()
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    pub fn wait_for_text(&mut self, text: &str, deadline: Instant) {
        self.wait_for_text_n(text, 1, deadline)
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

/// Runs a command to its end and returns its output.
pub fn output(exe: &Path, args: &[&str]) -> Output {
    Command::new(exe)
        .args(args)
        .env("RUST_LOG", "info")
        .stdin(Stdio::null())
        .output()
        .unwrap_or_else(|e| panic!("running {}: {e}", exe.display()))
}

/// Entries named `iox2_<prefix>_*` in /dev/shm and (recursively) under /tmp/iceoryx2.
pub fn leftovers(prefix: &str) -> Vec<String> {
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

/// A service prefix of this test process.
pub fn prefix(tag: &str) -> String {
    format!("f{}{tag}", std::process::id())
}

/// A path as the &str an argument list wants (the tests' paths are UTF-8).
pub fn path_str(p: &Path) -> &str {
    p.to_str().unwrap()
}

pub fn read_json(p: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&text).unwrap()
}

/// A small synthetic RBF model (deterministic), so the rbf path runs without a trained model.
pub fn synthetic_params() -> reach_shared::rbf::RbfParams {
    let n = 40;
    let mut seed = 0x9e37_79b9_7f4a_7c15u64;
    let mut r = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    reach_shared::rbf::RbfParams {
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
    }
}

/// Plant arguments common to the tests: scenario, log, summary, prefix, wait for a controller.
pub fn plant_args<'a>(scen: &'a str, log: &'a str, sum: &'a str, pfx: &'a str) -> Vec<&'a str> {
    vec![
        "--scenario",
        scen,
        "--log",
        log,
        "--summary",
        sum,
        "--service-prefix",
        pfx,
        "--wait-for-controller",
        "30",
    ]
}

/// The log's rows; also checks that the file ends with a whole line and that row k holds
/// t = k / rate (nothing lost, nothing out of order).
pub fn read_log_checked(p: &Path, rate_hz: f64) -> Vec<reach_shared::log::LogRow> {
    let text = std::fs::read_to_string(p).unwrap();
    assert!(
        text.ends_with('\n'),
        "{}: the last line is not whole",
        p.display()
    );
    let rows = reach_shared::log::read_file(p).unwrap();
    for (k, r) in rows.iter().enumerate() {
        assert_eq!(r.t, k as f64 / rate_hz, "row {k} of {}", p.display());
    }
    rows
}

/// How the plant got the torque of a log row.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// The teacher's torque for that very state (the controller answered in time).
    Answered,
    /// The previous row's torque (a miss: the plant held it).
    Held,
    /// The safe-hold brake around the position of the row where it began.
    Brake,
    Other,
}

/// Classifies each row of a log from a teacher-controlled run (default brake gains).
pub fn classify(rows: &[reach_shared::log::LogRow]) -> Vec<Source> {
    use reach_shared::control::Controller;
    use reach_shared::msg::StateSample;
    let mut teacher = Controller::teacher();
    let mut out = Vec::with_capacity(rows.len());
    let mut q_hold: Option<[f64; 3]> = None;
    for (i, r) in rows.iter().enumerate() {
        let s = StateSample {
            q: r.q,
            qd: r.qd,
            tip: r.tip,
            target: r.target,
            damping: r.damping,
            t: r.t,
            ..StateSample::ZERO
        };
        let answered = reach_shared::teacher::clip(teacher.compute(&s).tau);
        let brake = |qh: [f64; 3]| {
            let js = reach_shared::arm::JointState { q: r.q, qd: r.qd };
            reach_shared::hold::Brake::default().torque(&qh, &js, r.payload)
        };
        let src = if r.tau == answered {
            q_hold = None;
            Source::Answered
        } else if q_hold.is_some_and(|qh| r.tau == brake(qh)) {
            Source::Brake
        } else if r.tau == brake(r.q) {
            q_hold = Some(r.q);
            Source::Brake
        } else if i > 0 && r.tau == rows[i - 1].tau {
            Source::Held
        } else {
            Source::Other
        };
        out.push(src);
    }
    out
}

/// A controller played by the test itself on the plant's iceoryx2 services (to send what a real
/// controller never would).
pub struct FakeController {
    pub ports: reach_ipc::transport::ControllerPorts,
    services: reach_ipc::transport::Services,
    node: reach_ipc::iceoryx2::prelude::Node<reach_ipc::transport::Svc>,
    cfg: reach_ipc::iceoryx2::prelude::Config,
}

impl FakeController {
    pub fn open(pfx: &str) -> Self {
        use reach_ipc::transport::{self, ControllerPorts, Services};
        let cfg = transport::config(pfx, None).unwrap();
        let (node, _) = transport::open_node("fake-controller", &cfg).unwrap();
        let services = Services::open(&node, transport::Names::new(pfx).unwrap()).unwrap();
        let ports = ControllerPorts::open(&services).unwrap();
        FakeController {
            ports,
            services,
            node,
            cfg,
        }
    }

    /// The newest state, if one arrived (after a short sleep when none did).
    pub fn poll(&self) -> Option<reach_shared::msg::StateSample> {
        use reach_ipc::iceoryx2::port::update_connections::UpdateConnections;
        self.ports.torque.update_connections().unwrap();
        match reach_ipc::transport::receive_newest(&self.ports.state) {
            Ok((Some(st), _)) => Some(st),
            _ => {
                std::thread::sleep(Duration::from_micros(100));
                None
            }
        }
    }

    /// Publishes `t` and wakes the plant.
    pub fn answer(&self, t: reach_shared::msg::TorqueSample) {
        reach_ipc::transport::publish(&self.ports.torque, t).unwrap();
        self.ports.torque_notifier.notify().unwrap();
    }

    /// Closes the ports, services and node, and releases the domain's shared files.
    pub fn close(self) {
        let FakeController {
            ports,
            services,
            node,
            cfg,
        } = self;
        drop(ports);
        drop(services);
        drop(node);
        reach_ipc::transport::release_domain(&cfg);
    }
}
