//! The iceoryx2 runs: the real binaries, `reach-controller run` then `reach-plant`, as child
//! processes on a unique `--service-prefix`, pinned to their CPUs, in one `--wait` mode. The
//! plant records the per-sample histograms (`--hist-dir`); it is stopped with SIGINT after the
//! duration (it then publishes LAST, so the controller exits with `--exit-after-run`).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

use super::hist::Metrics;
use super::{KillOnDrop, wait_child};

/// Everything an iceoryx2 run needs.
pub struct IoxRun<'a> {
    pub bin_dir: &'a Path,
    pub model: &'a Path,
    pub scenario: &'a Path,
    pub wait: &'a str,
    pub duration_s: f64,
    pub period_ns: u64,
    pub deadline_us: Option<u64>,
    pub plant_cpu: Option<usize>,
    pub controller_cpu: Option<usize>,
    pub fifo: Option<i32>,
    pub mlock: bool,
    pub dir: &'a Path,
}

pub struct IoxResult {
    pub metrics: Metrics,
    pub plant: Value,
    pub controller: Value,
}

fn read_json(p: &Path) -> Result<Value, String> {
    let t = std::fs::read_to_string(p).map_err(|e| format!("cannot read {}: {e}", p.display()))?;
    serde_json::from_str(&t).map_err(|e| format!("bad JSON in {}: {e}", p.display()))
}

fn common(c: &mut Command, r: &IoxRun, prefix: &str, cpu: Option<usize>) {
    c.arg("--wait")
        .arg(r.wait)
        .arg("--service-prefix")
        .arg(prefix);
    if let Some(cpu) = cpu {
        c.arg("--cpu").arg(cpu.to_string());
    }
    if let Some(p) = r.fifo {
        c.arg("--fifo").arg(p.to_string());
    }
    if r.mlock {
        c.arg("--mlock");
    }
    if r.wait == "spin" {
        // Both sides poll: no wake-up is needed (docs/architecture.md, `--no-notify`).
        c.arg("--no-notify");
    }
    if let Some(d) = r.deadline_us {
        c.arg("--deadline-us").arg(d.to_string());
    }
}

pub fn run(r: &IoxRun) -> Result<IoxResult, String> {
    let ctrl_exe = r.bin_dir.join("reach-controller");
    let plant_exe = r.bin_dir.join("reach-plant");
    for e in [&ctrl_exe, &plant_exe] {
        if !e.exists() {
            return Err(format!(
                "{} not found: build it first (cargo build --release -p reach-plant -p \
                 reach-controller) or give --bin-dir",
                e.display()
            ));
        }
    }
    // SAFETY: getpid has no preconditions.
    let pid = unsafe { libc::getpid() };
    let prefix = format!("rbl{pid}{}", r.wait);
    let hdr_dir: PathBuf = r.dir.join("hdr");
    let file = |n: &str| {
        std::fs::File::create(r.dir.join(n)).map_err(|e| format!("cannot create {n}: {e}"))
    };

    let mut c = Command::new(&ctrl_exe);
    c.args(["run", "--controller", "rbf", "--model"])
        .arg(r.model)
        .args(["--exit-after-run", "--max-idle", "30", "--summary"])
        .arg(r.dir.join("controller.json"));
    common(&mut c, r, &prefix, r.controller_cpu);
    let mut ctrl = KillOnDrop(
        c.stdout(Stdio::null())
            .stderr(file("controller.log")?)
            .spawn()
            .map_err(|e| format!("cannot start {}: {e}", ctrl_exe.display()))?,
    );

    let mut p = Command::new(&plant_exe);
    p.arg("--scenario")
        .arg(r.scenario)
        .args([
            "--log",
            "/dev/null",
            "--wait-for-controller",
            "30",
            "--summary",
        ])
        .arg(r.dir.join("plant.json"))
        .arg("--hist-dir")
        .arg(&hdr_dir);
    common(&mut p, r, &prefix, r.plant_cpu);
    let plant_log = r.dir.join("plant.log");
    let mut plant = KillOnDrop(
        p.stdout(Stdio::null())
            .stderr(file("plant.log")?)
            .spawn()
            .map_err(|e| format!("cannot start {}: {e}", plant_exe.display()))?,
    );

    // The run starts when the plant says so (after the controller attached).
    let t0 = Instant::now();
    loop {
        let text = std::fs::read_to_string(&plant_log).unwrap_or_default();
        if text.contains("controller attached; starting") || text.contains("starting anyway") {
            break;
        }
        if let Ok(Some(st)) = plant.0.try_wait() {
            return Err(format!(
                "reach-plant exited early ({st}); see {}",
                plant_log.display()
            ));
        }
        if t0.elapsed() > Duration::from_secs(40) {
            return Err(format!(
                "reach-plant did not start within 40 s; see {}",
                plant_log.display()
            ));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let until = Instant::now() + Duration::from_secs_f64(r.duration_s);
    while Instant::now() < until {
        if let Ok(Some(_)) = plant.0.try_wait() {
            break; // the scenario ended first
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    // SAFETY: kill(2) on our own child's pid; at worst ESRCH if it already exited.
    unsafe { libc::kill(plant.0.id() as i32, libc::SIGINT) };
    wait_child(&mut plant.0, Duration::from_secs(20))?;
    if let Err(e) = wait_child(&mut ctrl.0, Duration::from_secs(10)) {
        // SAFETY: as above, our own child.
        unsafe { libc::kill(ctrl.0.id() as i32, libc::SIGTERM) };
        wait_child(&mut ctrl.0, Duration::from_secs(5)).map_err(|e2| format!("{e}; {e2}"))?;
    }
    let plant_json = read_json(&r.dir.join("plant.json"))?;
    let controller_json = read_json(&r.dir.join("controller.json")).unwrap_or(Value::Null);
    let metrics = Metrics::load(&hdr_dir, r.period_ns)?;
    Ok(IoxResult {
        metrics,
        plant: plant_json,
        controller: controller_json,
    })
}
