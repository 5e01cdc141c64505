//! `reach-bench latency`: latency and jitter histograms of the reach loop over iceoryx2 (the real
//! `reach-plant` and `reach-controller run` binaries, event-woken, spin and hybrid), with the
//! baselines in the same run: UDP on loopback (two processes) and an in-process thread hand-off
//! (the floor). Writes one `.hgrm` per metric and transport, `summary.json` and `latency.png`.
//! See docs/bench.md.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, ExitCode};
use std::time::{Duration, Instant};

use reach_shared::arm::{Arm, Geometry};
use reach_shared::control::{AdaptConfig, Controller};
use reach_shared::model::Model;
use reach_shared::runner::Runner;
use reach_shared::scenario::{Move, Scenario};
use serde_json::{Value, json};

mod baseline;
mod hist;
mod iox;
mod machine;
mod plot;

use baseline::Rt;
use hist::{Metrics, q_us};

/// A transport measured by `reach-bench latency`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Transport {
    /// iceoryx2, both daemons `--wait event` (woken by iceoryx2 events).
    #[value(name = "iox-event")]
    IoxEvent,
    /// iceoryx2, both daemons `--wait spin --no-notify` (busy-polling shared memory).
    #[value(name = "iox-spin")]
    IoxSpin,
    /// iceoryx2, both daemons `--wait hybrid` (their default: sleep, then poll).
    #[value(name = "iox-hybrid")]
    IoxHybrid,
    /// UDP datagrams on 127.0.0.1, blocking receive, controller in a second process.
    Udp,
    /// Two threads of one process, a spin-polled seqlock slot per direction.
    Inproc,
}

impl Transport {
    fn name(self) -> &'static str {
        match self {
            Transport::IoxEvent => "iox-event",
            Transport::IoxSpin => "iox-spin",
            Transport::IoxHybrid => "iox-hybrid",
            Transport::Udp => "udp",
            Transport::Inproc => "inproc",
        }
    }

    fn describe(self) -> &'static str {
        match self {
            Transport::IoxEvent => {
                "iceoryx2 shared memory, reach-plant/reach-controller --wait event (Listener)"
            }
            Transport::IoxSpin => {
                "iceoryx2 shared memory, reach-plant/reach-controller --wait spin --no-notify"
            }
            Transport::IoxHybrid => {
                "iceoryx2 shared memory, reach-plant/reach-controller --wait hybrid (default)"
            }
            Transport::Udp => "UDP on 127.0.0.1, blocking recv, two processes (baseline)",
            Transport::Inproc => "two threads, spin-polled seqlock slot (the floor)",
        }
    }
}

fn parse_duration(s: &str) -> Result<f64, String> {
    let s = s.trim();
    let (num, mul) = if let Some(v) = s.strip_suffix("ms") {
        (v, 1e-3)
    } else if let Some(v) = s.strip_suffix('s') {
        (v, 1.0)
    } else if let Some(v) = s.strip_suffix('m') {
        (v, 60.0)
    } else if let Some(v) = s.strip_suffix('h') {
        (v, 3600.0)
    } else {
        (s, 1.0)
    };
    let v: f64 = num
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a duration (e.g. 60, 60s, 10m, 500ms)"))?;
    if !(v.is_finite() && v > 0.0) {
        return Err(format!("duration `{s}` must be > 0"));
    }
    Ok(v * mul)
}

/// Flags of `reach-bench latency`.
#[derive(Debug, clap::Args)]
pub struct LatencyArgs {
    /// Loop rate, Hz (10 … 10000).
    #[arg(long, value_name = "HZ", default_value_t = 1000.0)]
    pub rate: f64,

    /// Measuring time per transport (60, 60s, 10m, 500ms).
    #[arg(long, value_name = "D", default_value = "10s", value_parser = parse_duration)]
    pub duration: f64,

    /// The RBF model the controller runs (same model on every transport).
    #[arg(
        long,
        value_name = "FILE",
        default_value = "models/default.safetensors"
    )]
    pub model: PathBuf,

    /// Output directory: summary.json, latency.png, TRANSPORT/NAME.hgrm, the daemons' logs.
    #[arg(long, value_name = "DIR", required_unless_present = "udp_controller")]
    pub out: Option<PathBuf>,

    /// Transports to measure, in this order.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "iox-event,iox-spin,iox-hybrid,udp,inproc"
    )]
    pub transports: Vec<Transport>,

    /// Load the other core while measuring: a busy thread streaming over 16 MiB on each CPU of
    /// --stress-cpus (default: the CPUs used by neither side, else the controller's CPU).
    #[arg(long)]
    pub stress: bool,

    /// CPUs to load with --stress.
    #[arg(long, value_name = "LIST", value_delimiter = ',')]
    pub stress_cpus: Vec<usize>,

    /// The plant's CPU (`--cpu` of reach-plant; the plant thread of the baselines).
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub plant_cpu: usize,

    /// The controller's CPU.
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub controller_cpu: usize,

    /// Do not pin either side (the default pins when the machine has 2+ CPUs).
    #[arg(long)]
    pub no_pin: bool,

    /// Ask for SCHED_FIFO at this priority on both sides (reported as granted or refused).
    #[arg(long, value_name = "PRIO")]
    pub fifo: Option<i32>,

    /// Pass --mlock to both daemons.
    #[arg(long)]
    pub mlock: bool,

    /// Torque deadline, µs after the state is published (default: half the period).
    #[arg(long, value_name = "US")]
    pub deadline_us: Option<u64>,

    /// Where reach-plant and reach-controller are (default: next to this executable).
    #[arg(long, value_name = "DIR")]
    pub bin_dir: Option<PathBuf>,

    /// Seed of the generated scenario (random reaching moves).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,

    /// Internal: run as the controller side of the UDP baseline, talking to this plant address.
    #[arg(long, hide = true, value_name = "ADDR")]
    pub udp_controller: Option<SocketAddr>,
}

/// A child process killed (SIGKILL) and reaped if still running when dropped.
pub(crate) struct KillOnDrop(pub Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// Waits up to `limit` for `c`; its stdout (if piped) on exit status 0.
pub(crate) fn wait_child(c: &mut Child, limit: Duration) -> Result<String, String> {
    let until = Instant::now() + limit;
    loop {
        match c.try_wait() {
            Ok(Some(st)) => {
                let mut out = String::new();
                if let Some(mut o) = c.stdout.take() {
                    use std::io::Read;
                    let _ = o.read_to_string(&mut out);
                }
                return if st.success() {
                    Ok(out)
                } else {
                    Err(format!("child {} exited with {st}", c.id()))
                };
            }
            Ok(None) if Instant::now() < until => std::thread::sleep(Duration::from_millis(10)),
            Ok(None) => return Err(format!("child {} did not exit in time", c.id())),
            Err(e) => return Err(format!("waiting for child {}: {e}", c.id())),
        }
    }
}

/// Gravity compensation of the true arm: the torque held before the first answer.
pub(crate) fn gravity_hold(r: &Runner) -> [f64; 3] {
    Arm::with_payload(r.payload())
        .gravity(&Geometry::new(&r.state().q))
        .to_array()
}

/// Random reaching moves, enough for `duration_s` at any speed (each move ends when the arm is
/// still, or after 3 s), adapting, no payload; starts and targets inside the workspace.
fn scenario(rate: f64, duration_s: f64, seed: u64) -> Result<Scenario, String> {
    let mut x = seed ^ 0x9e37_79b9_7f4a_7c15;
    let mut rnd = move || {
        // splitmix64
        x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = x;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    };
    let n = (duration_s / 0.25).ceil() as usize + 8;
    let moves = (0..n)
        .map(|_| Move {
            target: [
                0.30 + 0.15 * rnd(),
                -0.25 + 0.5 * rnd(),
                -0.35 + 0.30 * rnd(),
            ],
            damping: 450.0 + 400.0 * rnd(),
            payload_kg: 0.0,
            switch_within_m: 0.0,
            timeout_s: 3.0,
        })
        .collect();
    let s = Scenario {
        rate_hz: rate,
        start: [0.35, 0.0, -0.20],
        adapt: true,
        moves,
    };
    s.validate()
        .map_err(|e| format!("generated scenario: {e}"))?;
    Ok(s)
}

fn load_controller(model: &Path) -> Result<(Controller, usize), String> {
    let m = Model::load(model).map_err(|e| format!("{e}"))?;
    let net = m.network();
    let n = net.len();
    Ok((Controller::rbf(net, AdaptConfig::default()), n))
}

pub fn main(a: LatencyArgs) -> ExitCode {
    if let Some(addr) = a.udp_controller {
        let r = load_controller(&a.model).and_then(|(c, _)| {
            baseline::udp_controller(
                addr,
                c,
                Rt {
                    cpu: (!a.no_pin).then_some(a.controller_cpu),
                    fifo: a.fifo,
                },
            )
        });
        return match r {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("reach-bench latency (udp controller): {e}");
                ExitCode::from(1)
            }
        };
    }
    match run(&a) {
        Ok(()) => ExitCode::SUCCESS,
        Err((code, e)) => {
            eprintln!("reach-bench latency: {e}");
            ExitCode::from(code)
        }
    }
}

struct Measured {
    t: Transport,
    metrics: Metrics,
    extra: Value,
}

fn run(a: &LatencyArgs) -> Result<(), (u8, String)> {
    let bad = |m: String| (2u8, m);
    if !(10.0..=10_000.0).contains(&a.rate) {
        return Err(bad(format!("--rate {} is outside [10, 10000] Hz", a.rate)));
    }
    let out = a.out.clone().expect("required by clap");
    let period_ns = (1e9 / a.rate).round() as u64;
    let deadline_ns = a.deadline_us.map_or(period_ns / 2, |us| us * 1000);
    if deadline_ns == 0 || deadline_ns >= period_ns {
        return Err(bad(format!(
            "--deadline-us must be > 0 and below the period ({} µs)",
            period_ns / 1000
        )));
    }
    let (_, n_centers) = load_controller(&a.model).map_err(bad)?;
    std::fs::create_dir_all(&out).map_err(|e| bad(format!("{}: {e}", out.display())))?;
    let exe = std::env::current_exe().map_err(|e| (1, format!("current_exe: {e}")))?;
    let bin_dir = a
        .bin_dir
        .clone()
        .or_else(|| exe.parent().map(Path::to_path_buf))
        .unwrap_or_default();
    let scen = scenario(a.rate, a.duration, a.seed).map_err(|e| (1, e))?;
    let scen_path = out.join("scenario.toml");
    std::fs::write(&scen_path, scen.to_toml())
        .map_err(|e| (1, format!("{}: {e}", scen_path.display())))?;
    let model = std::fs::canonicalize(&a.model).unwrap_or(a.model.clone());

    let ncpu = std::thread::available_parallelism().map_or(1, |n| n.get());
    let pin = !a.no_pin && ncpu >= 2;
    let (pc, cc) = if pin {
        (Some(a.plant_cpu), Some(a.controller_cpu))
    } else {
        (None, None)
    };
    let stress_cpus: Vec<usize> = if !a.stress {
        Vec::new()
    } else if !a.stress_cpus.is_empty() {
        a.stress_cpus.clone()
    } else {
        let free: Vec<usize> = (0..ncpu)
            .filter(|c| Some(*c) != pc && Some(*c) != cc)
            .collect();
        if free.is_empty() {
            vec![a.controller_cpu.min(ncpu - 1)]
        } else {
            free
        }
    };
    let machine = machine::info();
    eprintln!(
        "reach-bench latency: {} Hz, {} s per transport, model {} ({} centers), deadline {} µs, \
         plant CPU {:?}, controller CPU {:?}, stress {:?}, out {}",
        a.rate,
        a.duration,
        a.model.display(),
        n_centers,
        deadline_ns / 1000,
        pc,
        cc,
        stress_cpus,
        out.display()
    );

    let samples = (a.duration * a.rate).round() as u64;
    let mut results: Vec<Measured> = Vec::new();
    let _stress = (!stress_cpus.is_empty()).then(|| machine::Stress::start(&stress_cpus));
    for &t in &a.transports {
        let dir = out.join(t.name());
        std::fs::create_dir_all(&dir).map_err(|e| (1, format!("{}: {e}", dir.display())))?;
        eprintln!("  {} ({}) ...", t.name(), t.describe());
        let started = Instant::now();
        let m = match t {
            Transport::IoxEvent | Transport::IoxSpin | Transport::IoxHybrid => {
                let wait = match t {
                    Transport::IoxEvent => "event",
                    Transport::IoxSpin => "spin",
                    _ => "hybrid",
                };
                let r = iox::run(&iox::IoxRun {
                    bin_dir: &bin_dir,
                    model: &model,
                    scenario: &scen_path,
                    wait,
                    duration_s: a.duration,
                    period_ns,
                    deadline_us: a.deadline_us,
                    plant_cpu: pc,
                    controller_cpu: cc,
                    fifo: a.fifo,
                    mlock: a.mlock,
                    dir: &dir,
                })
                .map_err(|e| (1, format!("{}: {e}", t.name())))?;
                let p = &r.plant;
                let c = &r.controller;
                Measured {
                    t,
                    metrics: r.metrics,
                    extra: json!({
                        "samples": p["samples"],
                        "misses": p["misses"],
                        "max_consecutive_misses": p["max_consecutive_misses"],
                        "late_period_starts": p["late_period_starts"],
                        "stale_torques": p["stale_torques"],
                        "controller_overruns": c["overruns"],
                        "ebp_steps": c["ebp_steps"],
                        "rt": {"plant": p["rt"], "controller": c["rt"]},
                    }),
                }
            }
            Transport::Inproc => {
                let (ctrl, _) = load_controller(&a.model).map_err(bad)?;
                let (r, gp, gc) = baseline::run_inproc(
                    &scen,
                    ctrl,
                    samples,
                    deadline_ns,
                    Rt {
                        cpu: pc,
                        fifo: a.fifo,
                    },
                    Rt {
                        cpu: cc,
                        fifo: a.fifo,
                    },
                );
                Measured {
                    t,
                    metrics: r.metrics,
                    extra: json!({
                        "samples": r.samples,
                        "misses": r.misses,
                        "late_period_starts": r.late_period_starts,
                        "rt": {"plant": gp, "controller": gc},
                    }),
                }
            }
            Transport::Udp => {
                let (r, gp, cj) = baseline::run_udp(
                    &exe,
                    &model,
                    &scen,
                    samples,
                    deadline_ns,
                    Rt {
                        cpu: pc,
                        fifo: a.fifo,
                    },
                    Rt {
                        cpu: cc,
                        fifo: a.fifo,
                    },
                    &dir.join("controller.log"),
                )
                .map_err(|e| (1, format!("udp: {e}")))?;
                Measured {
                    t,
                    metrics: r.metrics,
                    extra: json!({
                        "samples": r.samples,
                        "misses": r.misses,
                        "late_period_starts": r.late_period_starts,
                        "ebp_steps": cj["ebp_steps"],
                        "rt": {"plant": gp, "controller": cj["rt"]},
                    }),
                }
            }
        };
        hist::write_hgrm(&m.metrics, &dir).map_err(|e| (1, format!("{}: {e}", t.name())))?;
        let rt = m.metrics.get("round_trip");
        eprintln!(
            "    {:.1} s: {} samples, {} misses; round trip p50 {:.1} µs p99.9 {:.1} µs max {:.1} µs",
            started.elapsed().as_secs_f64(),
            m.extra["samples"],
            m.extra["misses"],
            q_us(rt, 0.5),
            q_us(rt, 0.999),
            rt.max() as f64 / 1e3
        );
        results.push(m);
    }
    drop(_stress);

    let summary = summarise(
        a,
        &machine,
        &results,
        n_centers,
        deadline_ns,
        &stress_cpus,
        (pc, cc),
    );
    let sp = out.join("summary.json");
    std::fs::write(
        &sp,
        serde_json::to_string_pretty(&summary).expect("plain data") + "\n",
    )
    .map_err(|e| (1, format!("{}: {e}", sp.display())))?;
    let title = format!(
        "reach loop at {} Hz, {} s per transport{} — {}",
        a.rate,
        a.duration,
        if a.stress { ", --stress" } else { "" },
        machine["cpu_model"].as_str().unwrap_or("")
    );
    let panel = |metric: &str, caption: &str| -> plot::Panel {
        (
            caption.to_string(),
            results
                .iter()
                .map(|m| (m.t.name().to_string(), hist::curve(m.metrics.get(metric))))
                .collect(),
        )
    };
    let png = out.join("latency.png");
    plot::plot(
        &png,
        &title,
        &[
            panel(
                "round_trip",
                "round trip (state published → torque received)",
            ),
            panel("wake_lateness", "plant wake-up lateness"),
        ],
    )
    .map_err(|e| (1, format!("plot {}: {e}", png.display())))?;
    print_table(&results);
    eprintln!(
        "wrote {}, {} and TRANSPORT/*.hgrm",
        sp.display(),
        png.display()
    );
    Ok(())
}

fn print_table(results: &[Measured]) {
    println!(
        "{:<11} {:>8} {:>6} | {:>8} {:>8} {:>8} {:>9} {:>8} | {:>9} {:>9} | {:>9}",
        "transport",
        "samples",
        "misses",
        "rt p50",
        "rt p99",
        "rt p99.9",
        "rt p99.99",
        "rt max",
        "wake p99.9",
        "jit p99.9",
        "comp p99.9"
    );
    for m in results {
        let rt = m.metrics.get("round_trip");
        println!(
            "{:<11} {:>8} {:>6} | {:>8.1} {:>8.1} {:>8.1} {:>9.1} {:>8.1} | {:>10.1} {:>9.1} | {:>10.1}",
            m.t.name(),
            m.extra["samples"].as_u64().unwrap_or(0),
            m.extra["misses"].as_u64().unwrap_or(0),
            q_us(rt, 0.5),
            q_us(rt, 0.99),
            q_us(rt, 0.999),
            q_us(rt, 0.9999),
            rt.max() as f64 / 1e3,
            q_us(m.metrics.get("wake_lateness"), 0.999),
            q_us(m.metrics.get("period_jitter"), 0.999),
            q_us(m.metrics.get("compute"), 0.999),
        );
    }
    println!("(µs; rt = round trip seen by the plant, comp = controller inference + EBP)");
}

#[allow(clippy::too_many_arguments)]
fn summarise(
    a: &LatencyArgs,
    machine: &Value,
    results: &[Measured],
    n_centers: usize,
    deadline_ns: u64,
    stress_cpus: &[usize],
    (pc, cc): (Option<usize>, Option<usize>),
) -> Value {
    let mut transports = serde_json::Map::new();
    for m in results {
        let mut v = json!({
            "description": m.t.describe(),
            "rate_hz": a.rate,
            "metrics": hist::json(&m.metrics),
        });
        if let (Value::Object(o), Value::Object(e)) = (&mut v, &m.extra) {
            for (k, x) in e {
                o.insert(k.clone(), x.clone());
            }
        }
        transports.insert(m.t.name().to_string(), v);
    }
    let p999 = |m: &Measured, name: &str| q_us(m.metrics.get(name), 0.999);
    let by = |t: Transport| results.iter().find(|m| m.t == t);
    let udp = by(Transport::Udp).map(|m| p999(m, "round_trip"));
    let mut rt_target = serde_json::Map::new();
    let mut comp_target = serde_json::Map::new();
    let mut miss_target = serde_json::Map::new();
    let mut vs_udp = serde_json::Map::new();
    for m in results {
        let r = p999(m, "round_trip");
        rt_target.insert(m.t.name().into(), json!({"p999_us": r, "met": r < 20.0}));
        let c = p999(m, "compute");
        comp_target.insert(m.t.name().into(), json!({"p999_us": c, "met": c < 25.0}));
        let misses = m.extra["misses"].as_u64().unwrap_or(u64::MAX);
        miss_target.insert(
            m.t.name().into(),
            json!({"misses": misses, "met": misses == 0}),
        );
        if let (Some(u), Transport::IoxEvent | Transport::IoxSpin | Transport::IoxHybrid) =
            (udp, m.t)
        {
            vs_udp.insert(
                m.t.name().into(),
                json!({"p999_us": r, "udp_p999_us": u, "below_udp": r < u}),
            );
        }
    }
    json!({
        "tool": "reach-bench latency",
        "command": std::env::args().collect::<Vec<_>>().join(" "),
        "rate_hz": a.rate,
        "period_us": 1e6 / a.rate,
        "deadline_us": deadline_ns as f64 / 1e3,
        "duration_s_per_transport": a.duration,
        "model": a.model.display().to_string(),
        "n_centers": n_centers,
        "stress": a.stress,
        "stress_cpus": stress_cpus,
        "plant_cpu": pc,
        "controller_cpu": cc,
        "fifo_requested": a.fifo,
        "machine": machine,
        "metrics": hist::NAMES.iter().zip(hist::MEANING).map(|(n, d)| (n.to_string(), Value::from(d))).collect::<serde_json::Map<_, _>>(),
        "units": "µs; percentiles from HdrHistogram (3 significant digits)",
        "transports": transports,
        "targets": {
            "round_trip_p999_below_20us": rt_target,
            "compute_p999_below_25us": {
                "n_centers": n_centers,
                "note": "live model; the N = 5000 figure is the criterion bench (cargo bench -p reach-shared --bench rbf)",
                "by_transport": comp_target,
            },
            "no_deadline_miss": miss_target,
            "iceoryx2_round_trip_p999_below_udp": vs_udp,
        },
    })
}
