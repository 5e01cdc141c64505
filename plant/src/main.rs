//! reach-plant: the simulated arm and the clock of the reach system.
//!
//! Every period k, on absolute deadlines: publish state k over iceoryx2, wait for torque k until
//! its deadline, integrate one period with it (or hold the last torque and count the miss), and
//! hand the log row to a writer thread. See docs/architecture.md.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use reach_ipc::wait::WaitMode;

mod period;
mod writer;

/// The simulated 3-DOF arm: runs a scenario in real time against `reach-controller run` over
/// iceoryx2 shared memory, writes the SPEC §7 trajectory log and a summary.
///
/// Exit status: 0 at the end of the scenario or on SIGINT/SIGTERM (log flushed, summary
/// printed); 2 for bad arguments or files; 3 when another plant already runs on the same
/// service prefix; 1 for any other failure.
#[derive(Debug, Parser)]
#[command(name = "reach-plant", version)]
pub struct Args {
    /// Scenario file (TOML, SPEC §7): rate, start, moves with targets, damping, payload.
    #[arg(long, value_name = "FILE")]
    pub scenario: PathBuf,

    /// Trajectory log to write (CSV, SPEC §7), one row per control sample, as `Runner::apply`
    /// returns it (bit for bit the in-process `simulate` log when no deadline was missed).
    #[arg(long, value_name = "FILE")]
    pub log: PathBuf,

    /// Write a JSON summary here at exit: samples, misses, safe holds, dropped log rows,
    /// per-move metrics and latency percentiles.
    #[arg(long, value_name = "FILE")]
    pub summary: Option<PathBuf>,

    /// Record per-sample HDR histograms (wake-up lateness, period jitter, round trip, uplink,
    /// downlink, the controller's inference, EBP and their sum, all ns) and write them to
    /// DIR/NAME.hdr (HdrHistogram V2) at exit. Used by `reach-bench latency`.
    #[arg(long, value_name = "DIR")]
    pub hist_dir: Option<PathBuf>,

    /// Standard deviation of Gaussian noise on the measured tip acceleration, m/s² (the
    /// accelerometer the controller's adaptation uses). Same meaning as in `simulate`.
    #[arg(long, value_name = "S", default_value_t = 0.0)]
    pub sensor_noise: f64,

    /// Seed of the sensor noise (and of the plant's run id).
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub seed: u64,

    /// How to wait for the period start and for the torque: `event` (sleep, then block in the
    /// iceoryx2 Listener), `spin` (busy-poll, one full core), `hybrid` (sleep until
    /// --spin-margin-us before the period, spin to it, then poll for the torque for
    /// --spin-budget-us before blocking in the Listener).
    #[arg(long, value_enum, default_value_t = WaitMode::Hybrid)]
    pub wait: WaitMode,

    /// Torque deadline, µs after the state is published (default: half the period). A torque
    /// arriving later is not applied: the last torque is held and a miss is counted.
    #[arg(long, value_name = "US")]
    pub deadline_us: Option<u64>,

    /// Hybrid/event: wake this long before the period starts and spin the rest (µs).
    #[arg(long, value_name = "US", default_value_t = 100)]
    pub spin_margin_us: u64,

    /// Hybrid: poll for the torque this long before falling back to the Listener (µs).
    #[arg(long, value_name = "US", default_value_t = 200)]
    pub spin_budget_us: u64,

    /// Do not fire the state notifier after publishing (only for a controller in `--wait spin`).
    #[arg(long)]
    pub no_notify: bool,

    /// At start, wait up to this long (s) for a controller to attach before the first period, so
    /// the run starts with no misses; 0 starts at once. If none attaches, the plant starts anyway
    /// (and brakes: see --hold-after) and says so.
    #[arg(long, value_name = "SECS", default_value_t = 0.0)]
    pub wait_for_controller: f64,

    /// Safe hold: after more than this many consecutive missed periods the plant brakes the arm
    /// around the position it had when the silence began (joint PD plus true gravity), until a
    /// torque arrives in time again.
    #[arg(long, value_name = "N", default_value_t = 2)]
    pub hold_after: u32,

    /// Protective stop: when any joint turns faster than this (rad/s) the controller has lost the
    /// arm; the plant brakes it, ignoring the controller, until it has rested for 0.3 s.
    #[arg(long, value_name = "RAD_S", default_value_t = 20.0)]
    pub speed_limit: f64,

    /// Protective stop, second trigger: when the tip is farther than this (m) from the segment
    /// between where the move began and its target, the controller has lost the arm even if it
    /// moves slowly; the plant brakes it as above. Not checked while the controller answers with
    /// its recovery move. 0 turns the track monitor off.
    #[arg(long, value_name = "M", default_value_t = reach_shared::hold::StopLimits::TRACK_LIMIT_M)]
    pub track_limit: f64,

    /// Brake stiffness of the safe hold and the protective stop, s⁻² (the brake is
    /// computed-torque on the plant's true model: τ = H (Kp Δq − Kd q̇) + h0).
    #[arg(long, value_name = "KP", default_value_t = reach_shared::hold::Brake::default().kp)]
    pub brake_kp: f64,

    /// Brake damping, s⁻¹ (default: critical damping of Kp).
    #[arg(long, value_name = "KD", default_value_t = reach_shared::hold::Brake::default().kd)]
    pub brake_kd: f64,

    /// Pin the real-time thread to this CPU (the log writer stays unpinned).
    #[arg(long, value_name = "N")]
    pub cpu: Option<usize>,

    /// Run the real-time thread SCHED_FIFO at this priority (1..99). Needs CAP_SYS_NICE or
    /// RLIMIT_RTPRIO; if refused the plant runs SCHED_OTHER and logs why.
    #[arg(long, value_name = "PRIO")]
    pub fifo: Option<i32>,

    /// Lock all memory (mlockall). Needs CAP_IPC_LOCK or a large RLIMIT_MEMLOCK; if refused the
    /// plant runs unlocked and logs why.
    #[arg(long)]
    pub mlock: bool,

    /// Prefix of the iceoryx2 service names (PREFIX/state, PREFIX/torque, ...) and of its files
    /// (iox2_PREFIX_*): plant and controller must use the same; parallel instances differ.
    #[arg(long, value_name = "PREFIX", default_value = reach_ipc::DEFAULT_PREFIX)]
    pub service_prefix: String,

    /// iceoryx2 configuration file (default: iceoryx2's lookup, e.g. /etc/iceoryx2/iceoryx2.toml,
    /// else built-in defaults). The file prefix is always set from --service-prefix.
    #[arg(long, value_name = "FILE")]
    pub iox_config: Option<PathBuf>,
}

fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .init();
}

fn main() -> ExitCode {
    let args = Args::parse();
    init_tracing();
    reach_ipc::init_iceoryx_logging();
    match period::run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err((code, msg)) => {
            tracing::error!("{msg}");
            ExitCode::from(code)
        }
    }
}
