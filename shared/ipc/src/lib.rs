//! reach-ipc: what `reach-plant` and `reach-controller` share around the iceoryx2 transport.
//!
//! - [`transport`]: iceoryx2 configuration, node (with dead-node cleanup), the services and the
//!   ports of each side, and allocation-free publish/receive/wait helpers;
//! - [`service`]: the iceoryx2 service type (`ipc` with allocation-free sample loans);
//! - [`wait`]: the wait strategies (`event`, `spin`, `hybrid`);
//! - [`controller_loop`]: the controller's per-sample path (shared by the daemon and the
//!   counting-allocator test);
//! - [`rt`]: CPU pinning, SCHED_FIFO, mlockall, each reported as granted or refused;
//! - [`signal`]: SIGINT/SIGTERM → a stop flag;
//! - [`clock`]: CLOCK_MONOTONIC, absolute sleeps;
//! - [`hist`]: fixed-size latency histograms.
//!
//! See docs/architecture.md for the protocol and the timing of one period.

pub mod clock;
pub mod controller_loop;
pub mod hist;
pub mod loop_hist;
pub mod rt;
pub mod service;
pub mod signal;
pub mod transport;
pub mod wait;

pub use iceoryx2;

/// Default `--service-prefix`.
pub const DEFAULT_PREFIX: &str = "reach";

/// Sets iceoryx2's own log level from `IOX2_LOG_LEVEL` (default: warnings and errors only, so a
/// refused port shows its cause).
pub fn init_iceoryx_logging() {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Warn);
}
