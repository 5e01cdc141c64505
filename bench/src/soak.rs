//! `reach-bench soak`: both daemons on randomized pick-and-place for a given time, adapting, with
//! per-cycle figures, a JSON summary, and a non-zero exit when a threshold fails.
//!
//! The plant cannot run an endless scenario (SPEC §7 scenarios are finite move lists), so the soak
//! writes one long scenario of random cycles (`soak/plan.rs`) that outlasts `--duration`, starts
//! `reach-controller run --controller rbf` and `reach-plant` as child processes on a service
//! prefix of their own, and stops the plant with SIGTERM when the time is up (the controller
//! follows on the plant's LAST sample). While they run it tails the plant's log (per-move metrics
//! with `MoveTracker`, the sample sequence), samples the RSS of both every second, and reads the
//! heartbeats both publish on `P/status` (misses, overruns, refused states). See docs/soak.md.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use reach_shared::rbf::Precision;
use reach_shared::runner::{MoveMetrics, MoveTracker};
use serde_json::{Value, json};

mod monitor;
mod plan;

use monitor::{Heartbeats, LogTail, StealClock, rss_kib};
use plan::Role;

/// `--max-rest-ripple-nm` without sensor noise, Nm (see the flag).
pub const DEFAULT_MAX_REST_RIPPLE_NM: f64 = 0.05;

/// Flags of `reach-bench soak`.
///
/// Exit status: 0 when every threshold holds; 1 when one fails (or a daemon failed); 2 for bad
/// arguments, missing binaries or an unusable model.
#[derive(Debug, clap::Args)]
pub struct SoakArgs {
    /// How long to run: seconds, or a number with a unit s, m, h or d (90s, 10m, 1h, 2d).
    #[arg(long, value_name = "D", default_value = "60s", value_parser = parse_duration)]
    pub duration: f64,

    /// Control rate of the plant, Hz.
    #[arg(long, value_name = "HZ", default_value_t = 1000.0)]
    pub rate: f64,

    /// Model of the adaptive controller (safetensors, SPEC §7).
    #[arg(
        long,
        value_name = "FILE",
        default_value = "models/default.safetensors"
    )]
    pub model: PathBuf,

    /// Output directory: scenario.toml, plant.csv (the plant's log), plant.json and
    /// controller.json (the daemons' summaries), their stderr, soak.json (this summary).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,

    /// Seed of the random cycles (pick and place positions, waypoints, payloads, C).
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub seed: u64,

    /// Where reach-plant and reach-controller are (default: next to this reach-bench).
    #[arg(long, value_name = "DIR")]
    pub bin_dir: Option<PathBuf>,

    /// Pin the plant's real-time thread to this CPU (default 0 when there are 2+ CPUs).
    #[arg(long, value_name = "N")]
    pub cpu_plant: Option<usize>,

    /// Pin the controller to this CPU (default 1 when there are 2+ CPUs).
    #[arg(long, value_name = "N")]
    pub cpu_controller: Option<usize>,

    /// Do not pin the daemons.
    #[arg(long)]
    pub no_pin: bool,

    /// Wait mode of both daemons (event, spin, hybrid).
    #[arg(long, value_name = "MODE", default_value = "hybrid")]
    pub wait: String,

    /// Arithmetic of the controller's forward pass (f64, or f32: distances and exp in single
    /// precision; `reach-controller run --precision`).
    #[arg(long, value_name = "P", default_value = "f64")]
    pub precision: String,

    /// Torque deadline of the plant (µs after publish; default: half the period).
    #[arg(long, value_name = "US")]
    pub deadline_us: Option<u64>,

    /// Ask both daemons for SCHED_FIFO at this priority (1..99; `--fifo` of `reach-plant` and
    /// `reach-controller run`). Each logs and reports in its summary (`rt`) whether it was
    /// granted; refused, it runs SCHED_OTHER. Default: SCHED_OTHER, pinned only.
    #[arg(long, value_name = "PRIO")]
    pub fifo: Option<i32>,

    /// Pass `--mlock` to both daemons (mlockall; reported in each summary's `rt`).
    #[arg(long)]
    pub mlock: bool,

    /// iceoryx2 service prefix (default: soak<pid>).
    #[arg(long, value_name = "PREFIX")]
    pub service_prefix: Option<String>,

    /// Threshold: every place error (tip to place position when the place move ends), mm.
    #[arg(long, value_name = "MM", default_value_t = 1.0)]
    pub max_place_error_mm: f64,

    /// Threshold on the final error of the free reaches after each release, mm (default: only
    /// reported).
    #[arg(long, value_name = "MM")]
    pub max_final_error_mm: Option<f64>,

    /// Threshold on the torque ripple at rest of every pick and place move (RMS of the
    /// torque's second difference while the tip is within 1 mm of the target; `MoveMetrics::
    /// rest_ripple`), Nm. A still torque at rest is 2e-8 to 6e-6 Nm on the daemons at 1 kHz, up
    /// to 3.4e-3 on a stop with deadline misses or a safe hold (10-minute soak, 2026-12-17); the
    /// EBP chatter of docs/adaptation.md ("Chatter at rest") was 0.1–0.23 Nm. Default: 0.05
    /// without sensor noise; with `--sensor-noise` only reported unless given (0.05 m/s² of
    /// noise alone ripples 0.066–0.068 Nm at rest, as much as chatter).
    #[arg(long, value_name = "NM")]
    pub max_rest_ripple_nm: Option<f64>,

    /// Standard deviation of Gaussian noise on the tip acceleration the plant measures, m/s²
    /// (`reach-plant --sensor-noise`, seeded with `--seed`).
    #[arg(long, value_name = "S", default_value_t = 0.0)]
    pub sensor_noise: f64,

    /// Threshold: RSS growth of each daemon after the warm-up, KiB.
    #[arg(long, value_name = "KIB", default_value_t = 1024)]
    pub max_rss_growth_kib: u64,

    /// Warm-up, s: RSS growth is measured from its end (default: 10 % of the duration, at least
    /// 30 s — the plant's 16 384-row log queue is touched page by page during its first 16 s at
    /// 1 kHz — at most 600 s, and never more than half the duration).
    #[arg(long, value_name = "S")]
    pub warmup: Option<f64>,

    /// Fail when the plant counts any deadline miss (default: misses are reported only).
    #[arg(long)]
    pub fail_on_misses: bool,

    /// Keep the plant's log after a passing run (it is always kept when a threshold fails; about
    /// 350 bytes per sample, 1.3 GB per hour at 1 kHz).
    #[arg(long)]
    pub keep_log: bool,

    /// No per-cycle lines on stdout.
    #[arg(long)]
    pub quiet: bool,

    /// Only write the plan (`--out`/scenario.toml) and exit: the same cycles can then be run
    /// in-process with `reach-controller simulate --controller rbf --scenario ...`, which gives
    /// the daemons' trajectory bit for bit when they miss no deadline.
    #[arg(long)]
    pub plan_only: bool,
}

/// Parses `90`, `90s`, `10m`, `1.5h`, `2d` into seconds.
pub fn parse_duration(s: &str) -> Result<f64, String> {
    let s = s.trim();
    let (num, unit) = match s.find(|c: char| c.is_ascii_alphabetic()) {
        Some(i) => (&s[..i], &s[i..]),
        None => (s, "s"),
    };
    let v: f64 = num
        .trim()
        .parse()
        .map_err(|_| format!("{s:?} is not a duration (e.g. 60, 90s, 10m, 1h)"))?;
    let mul = match unit {
        "s" => 1.0,
        "m" | "min" => 60.0,
        "h" => 3600.0,
        "d" => 86400.0,
        u => return Err(format!("unknown unit {u:?} in {s:?} (use s, m, h or d)")),
    };
    let d = v * mul;
    if !(d.is_finite() && d > 0.0) {
        return Err(format!("{s:?} must be a positive duration"));
    }
    Ok(d)
}

fn fail(msg: impl std::fmt::Display) -> ExitCode {
    eprintln!("reach-bench soak: error: {msg}");
    ExitCode::from(2)
}

/// A daemon child, SIGKILLed if it is still there when dropped.
struct Daemon {
    child: Option<Child>,
    name: &'static str,
    pid: u32,
    status: Option<ExitStatus>,
}

impl Daemon {
    fn spawn(name: &'static str, exe: &Path, args: &[String], out: &Path) -> Result<Self, String> {
        let file = |ext: &str| {
            std::fs::File::create(out.join(format!("{name}.{ext}")))
                .map_err(|e| format!("cannot create {name}.{ext} in {}: {e}", out.display()))
        };
        let child = Command::new(exe)
            .args(args)
            .stdin(Stdio::null())
            .stdout(file("stdout")?)
            .stderr(file("stderr")?)
            .spawn()
            .map_err(|e| format!("cannot start {}: {e}", exe.display()))?;
        Ok(Daemon {
            pid: child.id(),
            child: Some(child),
            name,
            status: None,
        })
    }

    /// Still running?
    fn alive(&mut self) -> bool {
        if let Some(c) = self.child.as_mut()
            && let Ok(Some(st)) = c.try_wait()
        {
            self.status = Some(st);
            self.child = None;
        }
        self.child.is_some()
    }

    fn terminate(&self) {
        if self.child.is_some() {
            // SAFETY: kill(2) on our own child's pid, which has not been reaped yet (so the pid
            // cannot have been reused).
            unsafe { libc::kill(self.pid as i32, libc::SIGTERM) };
        }
    }

    /// Waits up to `t` for the exit; SIGKILLs it after that. Returns true on a timely exit.
    fn wait_for(&mut self, t: Duration) -> bool {
        let end = Instant::now() + t;
        while self.alive() {
            if Instant::now() > end {
                if let Some(mut c) = self.child.take() {
                    let _ = c.kill();
                    self.status = c.wait().ok();
                }
                eprintln!(
                    "reach-bench soak: {} did not exit in time: killed",
                    self.name
                );
                return false;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        true
    }

    fn exit_ok(&self) -> bool {
        self.status.is_some_and(|s| s.success())
    }

    fn status_text(&self) -> String {
        self.status
            .map_or_else(|| "still running".into(), |s| s.to_string())
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        if let Some(c) = self.child.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// One completed pick-and-place cycle.
#[derive(Debug, Clone, serde::Serialize)]
struct CycleRecord {
    cycle: usize,
    /// Plant time when the place move ended, s.
    t_s: f64,
    payload_kg: f64,
    waypoints: usize,
    /// Final error of the free reach to the pick position (payload just released), mm.
    pick_error_mm: f64,
    /// Tip to place position when the place move ended, mm.
    place_error_mm: f64,
    place_damping: f64,
    place_rise_s: f64,
    place_overshoot_mm: f64,
    /// Torque ripple at rest (`MoveMetrics::rest_ripple`) of the pick and of the place move, Nm.
    pick_rest_ripple_nm: f64,
    place_rest_ripple_nm: f64,
    /// Largest joint speed in the cycle's moves (pick, waypoints, place), rad/s: the margin to
    /// the plant's protective stop.
    max_joint_speed: f64,
    /// The pick or the place move ended on its timeout rather than at rest.
    pick_timed_out: bool,
    place_timed_out: bool,
    /// Deadline misses of the plant during the cycle (from its heartbeats, ±100 ms).
    misses: u64,
    /// Controller overruns and refused states during the cycle (heartbeats).
    overruns: u64,
    rejected: u64,
    /// Log rows missing or out of order during the cycle.
    lost: u64,
    out_of_order: u64,
    rss_plant_kib: u64,
    rss_controller_kib: u64,
    /// CPU time stolen from this machine by its hypervisor during the cycle, ms, summed over
    /// the CPUs (`/proc/stat`; null where it has no steal column): misses in a cycle with a
    /// large steal are the host's stall, not the daemons'.
    steal_ms: Option<u64>,
}

#[derive(Debug, Clone, serde::Serialize)]
struct Check {
    name: &'static str,
    value: f64,
    limit: f64,
    pass: bool,
    detail: String,
}

/// Statistics of the finite values; NaN/Inf (an arm lost) are counted apart.
fn stats(v: &[f64]) -> Value {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    let non_finite = v.len() - s.len();
    if s.is_empty() {
        return json!({"count": 0, "non_finite": non_finite});
    }
    s.sort_by(f64::total_cmp);
    let pct = |p: f64| s[((s.len() - 1) as f64 * p).round() as usize];
    json!({
        "count": s.len(),
        "non_finite": non_finite,
        "mean": s.iter().sum::<f64>() / s.len() as f64,
        "p50": pct(0.5),
        "p99": pct(0.99),
        "max": s[s.len() - 1],
    })
}

fn read_json(p: &Path) -> Value {
    std::fs::read_to_string(p)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(Value::Null)
}

fn u(v: &Value, key: &str) -> u64 {
    v[key].as_u64().unwrap_or(0)
}

/// The moves the plant's summary marks lost, with whether the track monitor stopped them.
fn lost_moves(psum: &Value) -> Vec<(u64, bool)> {
    psum["moves"]
        .as_array()
        .into_iter()
        .flatten()
        .filter(|m| m["lost"].as_bool() == Some(true))
        .map(|m| (u(m, "index"), m["off_track"].as_bool() == Some(true)))
        .collect()
}

fn timed_out(m: &MoveMetrics, timeout_s: f64, rate: f64) -> bool {
    m.duration_s >= timeout_s - 1.5 / rate
}

pub fn main(a: SoakArgs) -> ExitCode {
    match run(&a) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => fail(e),
    }
}

/// Generates the run's plan and writes it to `OUT/scenario.toml` (creating `OUT`).
fn write_plan(a: &SoakArgs) -> Result<(plan::Plan, PathBuf), String> {
    std::fs::create_dir_all(&a.out)
        .map_err(|e| format!("cannot create --out {}: {e}", a.out.display()))?;
    let plan = plan::generate(a.rate, a.duration, a.seed);
    let scen_path = a.out.join("scenario.toml");
    std::fs::write(&scen_path, plan.scenario.to_toml())
        .map_err(|e| format!("cannot write {}: {e}", scen_path.display()))?;
    Ok((plan, scen_path))
}

fn run(a: &SoakArgs) -> Result<bool, String> {
    if !(a.rate.is_finite() && (10.0..=10_000.0).contains(&a.rate)) {
        return Err(format!("--rate {} must be in [10, 10000] Hz", a.rate));
    }
    if !["event", "spin", "hybrid"].contains(&a.wait.as_str()) {
        return Err(format!("--wait {} must be event, spin or hybrid", a.wait));
    }
    if Precision::from_name(&a.precision).is_none() {
        let names: Vec<_> = Precision::ALL.iter().map(|p| p.name()).collect();
        return Err(format!(
            "--precision {} must be one of {}",
            a.precision,
            names.join(", ")
        ));
    }
    if !(a.max_place_error_mm.is_finite() && a.max_place_error_mm > 0.0) {
        return Err("--max-place-error-mm must be > 0".into());
    }
    if let Some(p) = a.fifo.filter(|p| !(1..=99).contains(p)) {
        return Err(format!("--fifo {p} must be a priority in 1..=99"));
    }
    if !(a.sensor_noise.is_finite() && a.sensor_noise >= 0.0) {
        return Err("--sensor-noise must be a finite number >= 0 (m/s²)".into());
    }
    for (flag, v) in [
        ("--max-final-error-mm", a.max_final_error_mm),
        ("--max-rest-ripple-nm", a.max_rest_ripple_nm),
    ] {
        if v.is_some_and(|v| !(v.is_finite() && v > 0.0)) {
            return Err(format!("{flag} must be > 0"));
        }
    }
    // Sensor noise ripples a still torque as much as chatter: then the ripple is only
    // reported unless a limit is given.
    let max_ripple = a
        .max_rest_ripple_nm
        .or((a.sensor_noise == 0.0).then_some(DEFAULT_MAX_REST_RIPPLE_NM));
    let warmup = a
        .warmup
        .unwrap_or_else(|| (0.1 * a.duration).clamp(30.0, 600.0).min(0.5 * a.duration));
    if !(warmup.is_finite() && warmup >= 0.0 && warmup < a.duration) {
        return Err(format!(
            "--warmup {warmup} s must be >= 0 and shorter than --duration"
        ));
    }
    reach_shared::model::Model::load(&a.model).map_err(|e| e.to_string())?;
    if a.plan_only {
        let (plan, scen_path) = write_plan(a)?;
        println!(
            "reach-bench soak: {} cycles ({} moves) planned for {:.0} s at {} Hz, seed {}: {}",
            plan.cycles.len(),
            plan.scenario.moves.len(),
            a.duration,
            a.rate,
            a.seed,
            scen_path.display()
        );
        return Ok(true);
    }
    let bin_dir = match &a.bin_dir {
        Some(d) => d.clone(),
        None => std::env::current_exe()
            .map_err(|e| format!("cannot locate reach-bench: {e}"))?
            .parent()
            .ok_or("reach-bench has no parent directory")?
            .to_path_buf(),
    };
    let plant_exe = bin_dir.join("reach-plant");
    let ctrl_exe = bin_dir.join("reach-controller");
    for exe in [&plant_exe, &ctrl_exe] {
        if !exe.exists() {
            return Err(format!(
                "{} not found (cargo build --release -p reach-plant -p reach-controller, or pass \
                 --bin-dir)",
                exe.display()
            ));
        }
    }
    std::fs::create_dir_all(&a.out)
        .map_err(|e| format!("cannot create --out {}: {e}", a.out.display()))?;
    let prefix = a
        .service_prefix
        .clone()
        .unwrap_or_else(|| format!("soak{}", std::process::id()));
    reach_ipc::transport::check_prefix(&prefix).map_err(|e| e.to_string())?;
    reach_ipc::signal::install().map_err(|e| format!("cannot install signal handlers: {e}"))?;

    // The scenario.
    let (plan, scen_path) = write_plan(a)?;
    let log_path = a.out.join("plant.csv");
    let psum_path = a.out.join("plant.json");
    let csum_path = a.out.join("controller.json");
    for p in [&psum_path, &csum_path] {
        let _ = std::fs::remove_file(p);
    }
    let ncpu = std::thread::available_parallelism().map_or(1, |n| n.get());
    let (cpu_p, cpu_c) = if a.no_pin {
        (None, None)
    } else {
        (
            a.cpu_plant.or((ncpu >= 2).then_some(0)),
            a.cpu_controller.or((ncpu >= 2).then_some(1)),
        )
    };
    println!(
        "reach-bench soak: {:.0} s at {} Hz, {} cycles planned ({} moves), seed {}, sensor noise \
         {} m/s², model {}, prefix {prefix}, plant cpu {cpu_p:?}, controller cpu {cpu_c:?}, out {}",
        a.duration,
        a.rate,
        plan.cycles.len(),
        plan.scenario.moves.len(),
        a.seed,
        a.sensor_noise,
        a.model.display(),
        a.out.display()
    );

    reach_ipc::iceoryx2::prelude::set_log_level_from_env_or(
        reach_ipc::iceoryx2::prelude::LogLevel::Error,
    );
    // Listen to the heartbeats before the daemons start (this also creates the services).
    let mut hb = Heartbeats::open(&prefix)?;
    let s = |x: &str| x.to_string();
    let mut cargs = vec![
        s("run"),
        s("--controller"),
        s("rbf"),
        s("--model"),
        a.model.display().to_string(),
        s("--service-prefix"),
        prefix.clone(),
        s("--exit-after-run"),
        s("--wait"),
        a.wait.clone(),
        s("--precision"),
        a.precision.clone(),
        s("--summary"),
        csum_path.display().to_string(),
    ];
    let mut pargs = vec![
        s("--scenario"),
        scen_path.display().to_string(),
        s("--log"),
        log_path.display().to_string(),
        s("--summary"),
        psum_path.display().to_string(),
        s("--service-prefix"),
        prefix.clone(),
        s("--wait"),
        a.wait.clone(),
        s("--wait-for-controller"),
        s("30"),
    ];
    if let Some(c) = cpu_c {
        cargs.extend([s("--cpu"), c.to_string()]);
    }
    if let Some(c) = cpu_p {
        pargs.extend([s("--cpu"), c.to_string()]);
    }
    if a.sensor_noise > 0.0 {
        pargs.extend([
            s("--sensor-noise"),
            a.sensor_noise.to_string(),
            s("--seed"),
            a.seed.to_string(),
        ]);
    }
    if let Some(d) = a.deadline_us {
        pargs.extend([s("--deadline-us"), d.to_string()]);
        cargs.extend([s("--deadline-us"), d.to_string()]);
    }
    if let Some(p) = a.fifo {
        pargs.extend([s("--fifo"), p.to_string()]);
        cargs.extend([s("--fifo"), p.to_string()]);
    }
    if a.mlock {
        pargs.push(s("--mlock"));
        cargs.push(s("--mlock"));
    }
    let mut ctrl = Daemon::spawn("controller", &ctrl_exe, &cargs, &a.out)?;
    let mut plant = Daemon::spawn("plant", &plant_exe, &pargs, &a.out)?;
    let started = Instant::now();

    // The log appears once the plant has parsed its scenario.
    let mut tail = loop {
        if let Ok(t) = LogTail::open(&log_path, a.rate) {
            break t;
        }
        if !plant.alive() || started.elapsed() > Duration::from_secs(30) {
            return Err(format!(
                "the plant did not start ({}); see {}",
                plant.status_text(),
                a.out.join("plant.stderr").display()
            ));
        }
        std::thread::sleep(Duration::from_millis(20));
    };

    let mut tracker = MoveTracker::new();
    let mut closed = 0usize;
    let mut pick_metrics: Option<MoveMetrics> = None;
    // Largest joint speed since the last place move ended.
    let mut cycle_speed = 0.0f64;
    let mut cycles: Vec<CycleRecord> = Vec::new();
    let mut rss: Vec<(f64, u64, u64)> = Vec::new();
    let mut next_rss = Instant::now();
    let mut last = (0u64, 0u64, 0u64, 0u64, 0u64); // misses, overruns, rejected, lost, ooo
    let steal = StealClock::start();
    let mut interrupted = false;
    let mut early_exit: Option<String> = None;
    let deadline = started + Duration::from_secs_f64(a.duration);

    let mut process = |tail: &mut LogTail,
                       hb: &mut Heartbeats,
                       rss: &[(f64, u64, u64)],
                       cycles: &mut Vec<CycleRecord>,
                       quiet: bool|
     -> Result<(), String> {
        hb.poll();
        let mut ended: Vec<(MoveMetrics, f64)> = Vec::new();
        tail.poll(|row| {
            tracker.push(row);
            let done = tracker.completed();
            while closed < done.len() {
                ended.push((done[closed], row.t));
                closed += 1;
            }
        })
        .map_err(|e| format!("reading the plant's log: {e}"))?;
        for (m, t_end) in ended {
            let (cycle, role) = plan.roles[m.index as usize];
            cycle_speed = cycle_speed.max(m.max_joint_speed);
            match role {
                Role::Pick => pick_metrics = Some(m),
                Role::Waypoint => {}
                Role::Place => {
                    let cp = &plan.cycles[cycle];
                    let k = (t_end * a.rate).round() as u64;
                    let misses = hb.plant_misses_at(k);
                    let (overruns, rejected) = hb.controller_at(k);
                    let now = (misses, overruns, rejected, tail.gaps, tail.out_of_order);
                    let pick = pick_metrics
                        .take()
                        .filter(|p| p.index as usize == cp.pick_move);
                    let sc = &plan.scenario.moves;
                    let (rp, rc) = rss.last().map_or((0, 0), |r| (r.1, r.2));
                    let rec = CycleRecord {
                        cycle,
                        t_s: t_end,
                        payload_kg: cp.payload_kg,
                        waypoints: cp.waypoints,
                        pick_error_mm: pick.map_or(f64::NAN, |p| p.final_error * 1e3),
                        place_error_mm: m.final_error * 1e3,
                        place_damping: m.damping,
                        place_rise_s: m.rise_s,
                        place_overshoot_mm: m.overshoot * 1e3,
                        pick_rest_ripple_nm: pick.map_or(f64::NAN, |p| p.rest_ripple),
                        place_rest_ripple_nm: m.rest_ripple,
                        max_joint_speed: cycle_speed,
                        pick_timed_out: pick
                            .is_some_and(|p| timed_out(&p, sc[cp.pick_move].timeout_s, a.rate)),
                        place_timed_out: timed_out(&m, sc[cp.place_move].timeout_s, a.rate),
                        misses: now.0.saturating_sub(last.0),
                        overruns: now.1.saturating_sub(last.1),
                        rejected: now.2.saturating_sub(last.2),
                        lost: now.3 - last.3,
                        out_of_order: now.4 - last.4,
                        rss_plant_kib: rp,
                        rss_controller_kib: rc,
                        steal_ms: steal.lap(),
                    };
                    last = now;
                    cycle_speed = 0.0;
                    if !quiet {
                        println!(
                            "cycle {:>5}  t {:>8.1} s  load {:.2} kg  wp {}  pick {:>7.3} mm{}  \
                             place {:>7.3} mm{}  peak {:>4.1} rad/s  ripple {:.1e} Nm  misses +{}  \
                             overruns +{}  lost +{}  steal +{} ms  rss plant {:.2} MiB  \
                             controller {:.2} MiB",
                            rec.cycle,
                            rec.t_s,
                            rec.payload_kg,
                            rec.waypoints,
                            rec.pick_error_mm,
                            if rec.pick_timed_out { " (timeout)" } else { "" },
                            rec.place_error_mm,
                            if rec.place_timed_out {
                                " (timeout)"
                            } else {
                                ""
                            },
                            rec.max_joint_speed,
                            rec.place_rest_ripple_nm.max(rec.pick_rest_ripple_nm),
                            rec.misses,
                            rec.overruns,
                            rec.lost + rec.out_of_order,
                            rec.steal_ms.map_or("?".to_string(), |s| s.to_string()),
                            rec.rss_plant_kib as f64 / 1024.0,
                            rec.rss_controller_kib as f64 / 1024.0
                        );
                    }
                    cycles.push(rec);
                }
            }
        }
        Ok(())
    };

    loop {
        if reach_ipc::signal::stop_requested() {
            interrupted = true;
            break;
        }
        if Instant::now() >= next_rss {
            next_rss += Duration::from_secs(1);
            if let (Some(p), Some(c)) = (rss_kib(plant.pid), rss_kib(ctrl.pid)) {
                rss.push((started.elapsed().as_secs_f64(), p, c));
            }
        }
        process(&mut tail, &mut hb, &rss, &mut cycles, a.quiet)?;
        if !plant.alive() {
            early_exit = Some(format!("the plant exited early ({})", plant.status_text()));
            break;
        }
        if !ctrl.alive() {
            early_exit = Some(format!(
                "the controller exited early ({})",
                ctrl.status_text()
            ));
            break;
        }
        if Instant::now() >= deadline {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let wall_s = started.elapsed().as_secs_f64();
    let steal_total_ms = steal.total();

    // Stop: SIGTERM to the plant (it flushes its log, writes its summary and sends LAST, on
    // which the controller exits).
    plant.terminate();
    let plant_clean = plant.wait_for(Duration::from_secs(20));
    if !ctrl.wait_for(Duration::from_secs(5)) {
        ctrl.terminate();
    }
    let ctrl_clean = ctrl.wait_for(Duration::from_secs(10));
    process(&mut tail, &mut hb, &rss, &mut cycles, a.quiet)?;
    hb.close();
    let psum = read_json(&psum_path);
    let csum = read_json(&csum_path);

    // Figures.
    let place: Vec<f64> = cycles.iter().map(|c| c.place_error_mm).collect();
    let pick: Vec<f64> = cycles
        .iter()
        .map(|c| c.pick_error_mm)
        .filter(|x| !x.is_nan())
        .collect();
    let worst_place = cycles
        .iter()
        .max_by(|x, y| x.place_error_mm.total_cmp(&y.place_error_mm));
    // Ripple of every pick and place move (NaN for a cycle cut before its pick was seen).
    let ripple: Vec<f64> = cycles
        .iter()
        .flat_map(|c| [c.pick_rest_ripple_nm, c.place_rest_ripple_nm])
        .filter(|x| !x.is_nan())
        .collect();
    let worst_ripple = ripple.iter().copied().fold(0.0, f64::max);
    let speed: Vec<f64> = cycles.iter().map(|c| c.max_joint_speed).collect();
    let rss_growth = |sel: fn(&(f64, u64, u64)) -> u64| -> Value {
        let after: Vec<&(f64, u64, u64)> = rss.iter().filter(|r| r.0 >= warmup).collect();
        match after.first() {
            Some(first) => {
                let base = sel(first);
                let max = after.iter().map(|r| sel(r)).max().unwrap_or(base);
                let fin = sel(after[after.len() - 1]);
                json!({"at_warmup_end_kib": base, "max_after_warmup_kib": max, "final_kib": fin,
                       "growth_kib": max.saturating_sub(base),
                       "first_kib": rss.first().map(sel)})
            }
            None => json!(null),
        }
    };
    let rss_plant = rss_growth(|r| r.1);
    let rss_ctrl = rss_growth(|r| r.2);
    let transport_errors = |v: &Value| -> u64 {
        ["loan", "send", "receive"]
            .iter()
            .map(|k| v["transport_errors"][*k].as_u64().unwrap_or(0))
            .sum()
    };
    let dropped_rows = u(&psum, "dropped_rows");
    let plant_rows = u(&psum, "log_rows");
    let lost_total = tail.gaps
        + dropped_rows
        + transport_errors(&psum)
        + transport_errors(&csum)
        + tail.malformed
        + plant_rows.saturating_sub(tail.rows);
    let misses = u(&psum, "misses");

    // Thresholds.
    let mut checks = Vec::new();
    let mut check = |name, value: f64, limit: f64, pass: bool, detail: String| {
        checks.push(Check {
            name,
            value,
            limit,
            pass,
            detail,
        })
    };
    check(
        "daemons ran for the whole duration and stopped cleanly",
        0.0,
        0.0,
        early_exit.is_none() && plant_clean && ctrl_clean && plant.exit_ok() && ctrl.exit_ok(),
        format!(
            "{}plant {}, controller {}",
            early_exit
                .as_ref()
                .map_or(String::new(), |e| format!("{e}; ")),
            plant.status_text(),
            ctrl.status_text()
        ),
    );
    check(
        "at least one cycle completed",
        cycles.len() as f64,
        1.0,
        !cycles.is_empty(),
        String::new(),
    );
    let max_place = worst_place.map_or(f64::NAN, |c| c.place_error_mm);
    let over = cycles
        .iter()
        .filter(|c| c.place_error_mm.is_nan() || c.place_error_mm >= a.max_place_error_mm)
        .count();
    check(
        "every place error below the limit (mm)",
        max_place,
        a.max_place_error_mm,
        over == 0 && !cycles.is_empty(),
        format!(
            "{over} of {} cycles at or above the limit; worst: cycle {:?}",
            cycles.len(),
            worst_place.map(|c| c.cycle)
        ),
    );
    if let Some(lim) = a.max_final_error_mm {
        let worst = pick.iter().copied().fold(0.0, f64::max);
        check(
            "every free-reach final error below the limit (mm)",
            worst,
            lim,
            worst < lim,
            String::new(),
        );
    }
    if let Some(lim) = max_ripple {
        let over = ripple.iter().filter(|&&r| r >= lim).count();
        check(
            "every pick and place move's torque ripple at rest below the limit (Nm)",
            worst_ripple,
            lim,
            over == 0,
            format!("{over} of {} moves at or above the limit", ripple.len()),
        );
    }
    check(
        "no lost sample (log gaps, dropped rows, transport errors)",
        lost_total as f64,
        0.0,
        lost_total == 0,
        format!(
            "log gaps {}, malformed rows {}, rows in the log {} of {} the plant wrote, dropped {}, \
             transport errors plant {} controller {}",
            tail.gaps,
            tail.malformed,
            tail.rows,
            plant_rows,
            dropped_rows,
            transport_errors(&psum),
            transport_errors(&csum)
        ),
    );
    let stops = u(&psum, "protective_stops");
    let lost = lost_moves(&psum);
    check(
        "no protective stop (the controller never lost the arm)",
        stops as f64,
        0.0,
        stops == 0,
        format!(
            "{} by the track monitor; {} periods braked; {} samples of recovery by the \
             controller; lost moves: {}",
            u(&psum, "track_stops"),
            u(&psum, "protective_stop_periods"),
            u(&csum, "recovery_samples"),
            if lost.is_empty() {
                "none".to_string()
            } else {
                lost.iter()
                    .map(|(i, track)| format!("{i} ({})", if *track { "track" } else { "speed" }))
                    .collect::<Vec<_>>()
                    .join(", ")
            }
        ),
    );
    check(
        "no out-of-order sample",
        tail.out_of_order as f64,
        0.0,
        tail.out_of_order == 0,
        String::new(),
    );
    check(
        "no NaN or Inf in the log",
        tail.non_finite as f64,
        0.0,
        tail.non_finite == 0,
        String::new(),
    );
    for (who, v) in [("plant", &rss_plant), ("controller", &rss_ctrl)] {
        let g = v["growth_kib"].as_u64();
        check(
            if who == "plant" {
                "plant RSS growth after warm-up (KiB)"
            } else {
                "controller RSS growth after warm-up (KiB)"
            },
            g.map_or(f64::NAN, |g| g as f64),
            a.max_rss_growth_kib as f64,
            g.is_some_and(|g| g < a.max_rss_growth_kib),
            format!("warm-up {warmup:.0} s; {v}"),
        );
    }
    check(
        if a.fail_on_misses {
            "no deadline miss"
        } else {
            "deadline misses (reported, not a threshold)"
        },
        misses as f64,
        0.0,
        !a.fail_on_misses || misses == 0,
        format!(
            "max {} in a row, {} safe hold(s), {} stale torques; controller: {} overruns ({} late \
             states, {} late answers), {} states skipped",
            u(&psum, "max_consecutive_misses"),
            u(&psum, "safe_holds"),
            u(&psum, "stale_torques"),
            u(&csum, "overruns"),
            u(&csum, "late_states"),
            u(&csum, "late_answers"),
            u(&csum, "skipped")
        ) + &steal_total_ms.map_or(String::new(), |s| {
            format!(
                "; CPU time stolen by the hypervisor during the run {s} ms (per cycle: `steal_ms`)"
            )
        }),
    );
    let pass = checks.iter().all(|c| c.pass);

    let mut psum_short = psum.clone();
    if let Some(o) = psum_short.as_object_mut() {
        o.remove("moves");
    }
    // At most ~600 RSS samples in the summary.
    let stride = rss.len().div_ceil(600).max(1);
    let rss_samples: Vec<_> = rss.iter().step_by(stride).collect();
    let summary = json!({
        "pass": pass,
        "interrupted": interrupted,
        "config": {
            "duration_s": a.duration, "rate_hz": a.rate, "model": a.model.display().to_string(),
            "seed": a.seed, "wait": a.wait, "precision": a.precision, "deadline_us": a.deadline_us,
            "fifo": a.fifo, "mlock": a.mlock,
            "cpu_plant": cpu_p, "cpu_controller": cpu_c, "service_prefix": prefix,
            "warmup_s": warmup, "bin_dir": bin_dir.display().to_string(),
            "max_place_error_mm": a.max_place_error_mm,
            "max_final_error_mm": a.max_final_error_mm,
            "max_rest_ripple_nm": max_ripple, "sensor_noise": a.sensor_noise,
            "max_rss_growth_kib": a.max_rss_growth_kib, "fail_on_misses": a.fail_on_misses,
        },
        "wall_s": wall_s,
        "plant_time_s": psum["plant_time_s"],
        "cycles_planned": plan.cycles.len(),
        "cycles_completed": cycles.len(),
        "place_error_mm": stats(&place),
        "final_error_mm": stats(&pick),
        "rest_ripple_nm": stats(&ripple),
        "max_joint_speed": stats(&speed),
        "place_timeouts": cycles.iter().filter(|c| c.place_timed_out).count(),
        "pick_timeouts": cycles.iter().filter(|c| c.pick_timed_out).count(),
        "samples": u(&psum, "samples"),
        "misses": misses,
        "vm_steal_ms": steal_total_ms,
        "max_consecutive_misses": u(&psum, "max_consecutive_misses"),
        "safe_holds": u(&psum, "safe_holds"),
        "protective_stops": stops,
        "track_stops": u(&psum, "track_stops"),
        "lost_moves": lost.iter().map(|(i, track)| json!({"move": i, "off_track": track})).collect::<Vec<_>>(),
        "stale_torques": u(&psum, "stale_torques"),
        "controller_overruns": u(&csum, "overruns"),
        "controller_skipped": u(&csum, "skipped"),
        "refused_states": u(&csum, "rejected"),
        "ebp_steps": u(&csum, "ebp_steps"),
        "ebp_resets": u(&csum, "resets"),
        "lost_samples": lost_total,
        "log": {"rows": tail.rows, "gaps": tail.gaps, "out_of_order": tail.out_of_order,
                "malformed": tail.malformed, "non_finite": tail.non_finite},
        "rss": {"plant": rss_plant, "controller": rss_ctrl},
        "checks": checks,
        "cycles": cycles,
        "rss_samples": rss_samples,
        "plant_summary": psum_short,
        "controller_summary": csum,
    });
    let sum_path = a.out.join("soak.json");
    std::fs::write(
        &sum_path,
        serde_json::to_string_pretty(&summary).expect("plain data") + "\n",
    )
    .map_err(|e| format!("cannot write {}: {e}", sum_path.display()))?;

    println!(
        "reach-bench soak: {} cycles in {wall_s:.1} s, {} samples; place error max {:.3} mm, \
         free-reach final error max {:.3} mm; rest ripple max {worst_ripple:.1e} Nm; peak joint \
         speed {:.1} rad/s; {misses} misses; {lost_total} lost, {} out of order; \
         RSS growth after warm-up plant {} KiB, controller {} KiB",
        cycles.len(),
        u(&psum, "samples"),
        max_place,
        pick.iter().copied().fold(f64::NAN, f64::max),
        speed.iter().copied().fold(0.0, f64::max),
        tail.out_of_order,
        rss_plant["growth_kib"],
        rss_ctrl["growth_kib"],
    );
    // What each daemon got of pinning, SCHED_FIFO and mlockall (asked or not).
    let rt = |sum: &Value| {
        let r = &sum["rt"];
        format!("cpu {} fifo {} mlock {}", r["cpu"], r["fifo"], r["mlock"])
    };
    println!("  real-time: plant {}; controller {}", rt(&psum), rt(&csum));
    for c in summary["checks"].as_array().into_iter().flatten() {
        println!(
            "  [{}] {}: {} (limit {}) {}",
            if c["pass"].as_bool() == Some(true) {
                "pass"
            } else {
                "FAIL"
            },
            c["name"].as_str().unwrap_or(""),
            c["value"],
            c["limit"],
            c["detail"].as_str().unwrap_or("")
        );
    }
    println!(
        "reach-bench soak: {} — summary {}",
        if pass { "PASS" } else { "FAIL" },
        sum_path.display()
    );
    if pass && !a.keep_log {
        let _ = std::fs::remove_file(&log_path);
    }
    Ok(pass)
}

#[cfg(test)]
mod tests {
    use super::parse_duration;

    #[test]
    fn durations() {
        assert_eq!(parse_duration("60").unwrap(), 60.0);
        assert_eq!(parse_duration("90s").unwrap(), 90.0);
        assert_eq!(parse_duration("10m").unwrap(), 600.0);
        assert_eq!(parse_duration("1.5h").unwrap(), 5400.0);
        assert_eq!(parse_duration("2d").unwrap(), 172_800.0);
        assert!(parse_duration("0").is_err());
        assert!(parse_duration("5x").is_err());
        assert!(parse_duration("abc").is_err());
    }
}
