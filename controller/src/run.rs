//! `reach-controller run`: the fixed-rate controller daemon over iceoryx2 (issue 5).
//!
//! Waits for state k from `reach-plant`, computes torque k, publishes it, and only then runs the
//! EBP update (SPEC §6). The per-sample path is `reach_ipc::controller_loop` (allocation-free,
//! checked by a counting-allocator test there); this file is the CLI, the set-up, the
//! housekeeping every 100 ms (heartbeat, plant presence, idle timeout) and the summary.

use std::path::PathBuf;
use std::process::ExitCode;

use reach_ipc::clock::now_ns;
use reach_ipc::controller_loop::{ControllerLoop, LoopConfig, Served};
use reach_ipc::rt::{self, RtRequest};
use reach_ipc::signal;
use reach_ipc::transport::{self, ControllerPorts, Services, SetupError};
use reach_ipc::wait::WaitMode;
use reach_shared::control::Controller;

use crate::ControllerArg;

/// Flags of `reach-controller run`.
///
/// Exit status: 0 on SIGINT/SIGTERM, after --max-idle, or at the end of the plant's run with
/// --exit-after-run; 2 for bad arguments or an unusable model; 3 when another controller is
/// already running on the same service prefix; 1 for any other failure.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// The control law: `teacher` (the model-based law of SPEC §2 on the nominal arm) or `rbf`
    /// (the network from --model; it adapts on-line when the plant's scenario says adapt = true).
    #[arg(long, value_enum, default_value = "teacher")]
    pub controller: ControllerArg,

    #[command(flatten)]
    pub adapt: crate::AdaptArgs,

    /// Model file (safetensors, SPEC §7); required with `--controller rbf`.
    #[arg(long, value_name = "FILE")]
    pub model: Option<PathBuf>,

    /// Arithmetic of the network's forward pass (`--controller rbf`).
    #[arg(long, value_enum, default_value_t = crate::PrecisionArg::F64)]
    pub precision: crate::PrecisionArg,

    /// How to wait for the state: `event` (block in the iceoryx2 Listener), `spin` (busy-poll,
    /// one full core), `hybrid` (sleep until --spin-margin-us before the next state is due, then
    /// poll; fall back to the Listener if it does not come within half a period).
    #[arg(long, value_enum, default_value_t = WaitMode::Hybrid)]
    pub wait: WaitMode,

    /// A torque sent later than this after the state was published counts as an overrun (µs;
    /// default: half the plant's period, the plant's default deadline).
    #[arg(long, value_name = "US")]
    pub deadline_us: Option<u64>,

    /// Hybrid: wake this long before the next state is due (µs).
    #[arg(long, value_name = "US", default_value_t = 100)]
    pub spin_margin_us: u64,

    /// Do not fire the torque notifier after each send (only for a plant in `--wait spin`).
    #[arg(long)]
    pub no_notify: bool,

    /// Pin the controller thread to this CPU.
    #[arg(long, value_name = "N")]
    pub cpu: Option<usize>,

    /// Run SCHED_FIFO at this priority (1..99). Needs CAP_SYS_NICE or RLIMIT_RTPRIO; if refused
    /// the controller runs SCHED_OTHER and logs why.
    #[arg(long, value_name = "PRIO")]
    pub fifo: Option<i32>,

    /// Lock all memory (mlockall). Needs CAP_IPC_LOCK or a large RLIMIT_MEMLOCK; if refused the
    /// controller runs unlocked and logs why.
    #[arg(long)]
    pub mlock: bool,

    /// Prefix of the iceoryx2 service names and files; must match the plant's.
    #[arg(long, value_name = "PREFIX", default_value = reach_ipc::DEFAULT_PREFIX)]
    pub service_prefix: String,

    /// iceoryx2 configuration file (default: iceoryx2's own lookup, else built-in defaults).
    #[arg(long, value_name = "FILE")]
    pub iox_config: Option<PathBuf>,

    /// Exit (status 0) once no plant has been attached for this long (s). Default: run until a
    /// signal.
    #[arg(long, value_name = "SECS")]
    pub max_idle: Option<f64>,

    /// Exit (status 0) when the plant's run ends (its last sample, or the plant disappears).
    #[arg(long)]
    pub exit_after_run: bool,

    /// Write a JSON summary here at exit.
    #[arg(long, value_name = "FILE")]
    pub summary: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stop {
    Signal,
    RunEnded,
    PlantGone,
    Idle,
}

fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
}

fn setup_err(e: SetupError) -> (u8, String) {
    match e {
        SetupError::Busy(m) => (3, m),
        SetupError::Prefix(m) | SetupError::Config(m) => (2, m),
        SetupError::Iceoryx(m) => (1, m),
    }
}

/// Runs the daemon until the plant stops or SIGINT/SIGTERM.
pub fn run(args: RunArgs) -> ExitCode {
    init_tracing();
    reach_ipc::init_iceoryx_logging();
    match daemon(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err((code, msg)) => {
            tracing::error!("{msg}");
            ExitCode::from(code)
        }
    }
}

fn daemon(a: &RunArgs) -> Result<(), (u8, String)> {
    if let Some(s) = a.max_idle
        && !(s.is_finite() && s >= 0.0)
    {
        return Err((2, "--max-idle must be >= 0 seconds".into()));
    }
    let adapt = a.adapt.config().map_err(|m| (2, m))?;
    let mut ctrl = crate::simulate::build_controller_with(
        a.controller,
        a.model.as_deref(),
        adapt,
        a.precision.get(),
    )
    .map_err(|(m, c)| (c, m))?;
    signal::install().map_err(|e| (1, format!("cannot install signal handlers: {e}")))?;
    let cfg = transport::config(&a.service_prefix, a.iox_config.as_deref()).map_err(setup_err)?;
    let (node, _cleanup) = transport::open_node("reach-controller", &cfg).map_err(setup_err)?;
    let names = transport::Names::new(&a.service_prefix).map_err(setup_err)?;
    let services = Services::open(&node, names).map_err(setup_err)?;
    let ports = ControllerPorts::open(&services).map_err(setup_err)?;
    // SAFETY: getpid has no preconditions.
    let pid = unsafe { libc::getpid() } as u64;
    let controller_id = (now_ns() ^ (pid << 40)) | 1;
    let mut lp = ControllerLoop::new(
        ports,
        LoopConfig {
            wait: a.wait,
            notify: !a.no_notify,
            deadline_ns: a.deadline_us.map(|us| us * 1000),
            spin_margin_ns: a.spin_margin_us * 1000,
        },
        controller_id,
    );
    tracing::info!(
        "reach-controller run: {} controller{}, wait {}, services {}/*, controller id {:#018x}",
        match a.controller {
            ControllerArg::Teacher => "teacher",
            ControllerArg::Rbf => "rbf",
            ControllerArg::SlotineLi => "slotine-li",
        },
        ctrl.network().map_or(String::new(), |n| format!(
            " ({} centers, {})",
            n.len(),
            n.precision().name()
        )),
        a.wait,
        a.service_prefix,
        controller_id
    );
    let granted = rt::apply(
        "reach-controller",
        RtRequest {
            cpu: a.cpu,
            fifo: a.fifo,
            mlock: a.mlock,
        },
    );
    let started = now_ns();
    let stop = serve(a, &services, &mut lp, &mut ctrl);
    let wall_s = (now_ns() - started) as f64 / 1e9;
    summarise(a, stop, &lp, &ctrl, &granted, wall_s)?;
    drop(lp);
    drop(services);
    drop(node);
    transport::release_domain(&cfg);
    Ok(())
}

const HOUSEKEEPING_NS: u64 = 100_000_000;

fn serve(a: &RunArgs, services: &Services, lp: &mut ControllerLoop, ctrl: &mut Controller) -> Stop {
    let mut next_hk = now_ns() + HOUSEKEEPING_NS;
    let mut last_plant_seen = now_ns();
    let mut served_a_plant = false;
    let mut refused_logged = false;
    // A plant that stops answering without its LAST sample (killed) is reported once.
    let mut last_served = now_ns();
    let mut silence_reported = true;
    let max_idle_ns = a.max_idle.map(|s| (s * 1e9) as u64);
    loop {
        if signal::stop_requested() {
            return Stop::Signal;
        }
        let now = now_ns();
        if let Err(_e) = lp.wait(next_hk.saturating_sub(now).max(1_000)) {
            lp.stats.errors.count(reach_ipc::transport::HotError::Wait);
            // A broken listener must not become a busy loop.
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        match lp.serve(ctrl) {
            Ok(Served::Torque { seq, new_plant }) => {
                served_a_plant = true;
                last_served = now_ns();
                silence_reported = false;
                if new_plant {
                    tracing::info!(
                        "plant {:#018x} attached (first sample {seq}); controller history reset",
                        lp.plant_id()
                    );
                }
            }
            Ok(Served::Finished { plant_id, seq }) => {
                tracing::info!("plant {plant_id:#018x} finished its run after {seq} samples");
                silence_reported = true;
                if a.exit_after_run {
                    return Stop::RunEnded;
                }
            }
            Ok(Served::Refused { version }) if !refused_logged => {
                refused_logged = true;
                tracing::error!(
                    "ignoring states with protocol version {version} (this build speaks {})",
                    reach_shared::msg::PROTOCOL_VERSION
                );
            }
            Ok(_) => {}
            Err(_) => {}
        }
        let now = now_ns();
        if now >= next_hk {
            next_hk = now + HOUSEKEEPING_NS;
            lp.heartbeat(ctrl);
            if !silence_reported && now.saturating_sub(last_served) >= 2 * HOUSEKEEPING_NS {
                silence_reported = true;
                tracing::warn!(
                    "plant {:#018x} silent for {} ms without ending its run (stopped or \
                     crashed); waiting for a plant",
                    lp.plant_id(),
                    now.saturating_sub(last_served) / 1_000_000
                );
            }
            if services.plant_attached() {
                last_plant_seen = now;
            } else {
                if a.exit_after_run && served_a_plant {
                    tracing::warn!("the plant disappeared without marking the end of its run");
                    return Stop::PlantGone;
                }
                if let Some(m) = max_idle_ns
                    && now.saturating_sub(last_plant_seen) >= m
                {
                    return Stop::Idle;
                }
            }
        }
    }
}

fn summarise(
    a: &RunArgs,
    stop: Stop,
    lp: &ControllerLoop,
    ctrl: &Controller,
    granted: &rt::RtGranted,
    wall_s: f64,
) -> Result<(), (u8, String)> {
    let s = &lp.stats;
    let c = ctrl.counters();
    let stop_s = match stop {
        Stop::Signal => signal::signal_name(signal::signal_number()).to_string(),
        Stop::RunEnded => "end of the plant's run".to_string(),
        Stop::PlantGone => "plant gone".to_string(),
        Stop::Idle => "idle timeout".to_string(),
    };
    tracing::info!(
        "reach-controller summary: stopped by {stop_s} after {wall_s:.3} s; {} torques sent to {} \
         plant run(s), {} overruns ({} late states, {} late answers), {} states skipped, {} \
         refused (safe torque), {} EBP steps ({} refused, {} resets), {} protective stops of the \
         plant ({} samples of recovery), {} transport errors",
        s.samples,
        s.plants,
        s.overruns,
        s.late_states,
        s.late_answers,
        s.skipped,
        s.safe_torques,
        c.ebp_steps,
        c.ebp_refused,
        c.resets,
        c.protective_stops,
        c.recovery_samples,
        s.errors.total()
    );
    tracing::info!(
        "uplink {}; compute {}; turnaround {}",
        lp.uplink.percentiles(),
        lp.compute.percentiles(),
        lp.turnaround.percentiles()
    );
    if let Some(path) = &a.summary {
        let pj = |h: &reach_ipc::hist::Histogram| -> serde_json::Value {
            serde_json::from_str(&h.percentiles().to_json()).expect("valid JSON")
        };
        let v = serde_json::json!({
            "role": "controller",
            "controller": match a.controller { ControllerArg::Teacher => "teacher", ControllerArg::Rbf => "rbf", ControllerArg::SlotineLi => "slotine-li" },
            "stopped_by": stop_s,
            "precision": ctrl.network().map(|n| n.precision().name()),
            "wait": a.wait.name(),
            "wall_s": wall_s,
            "samples": s.samples,
            "plant_runs": s.plants,
            "runs_finished": s.runs_finished,
            "overruns": s.overruns,
            "late_states": s.late_states,
            "late_answers": s.late_answers,
            "skipped": s.skipped,
            "safe_torques": s.safe_torques,
            "version_mismatch": s.version_mismatch,
            "empty_wakeups": s.empty_wakeups,
            "ebp_steps": c.ebp_steps,
            "ebp_refused": c.ebp_refused,
            "resets": c.resets,
            "rejected": c.rejected,
            "protective_stops": c.protective_stops,
            "recovery_samples": c.recovery_samples,
            "transport_errors": {
                "loan": s.errors.loan, "send": s.errors.send, "receive": s.errors.receive,
                "notify": s.errors.notify, "wait": s.errors.wait,
            },
            "rt": {"cpu": granted.cpu, "fifo": granted.fifo, "mlock": granted.mlock,
                   "detail": granted.lines},
            "period_us": lp.period_ns() as f64 / 1e3,
            "timing": {
                "uplink": pj(&lp.uplink),
                "compute": pj(&lp.compute),
                "turnaround": pj(&lp.turnaround),
                "ebp": pj(&lp.ebp),
            },
        });
        let text = serde_json::to_string_pretty(&v).expect("plain data");
        std::fs::write(path, text + "\n")
            .map_err(|e| (1, format!("cannot write summary {}: {e}", path.display())))?;
    }
    Ok(())
}
