//! Wait strategies of both daemons.
//!
//! - `event`: block in the iceoryx2 Listener (with a timeout) until the peer's notifier fires.
//!   Cheapest on CPU; each sample pays an OS wake-up (SPEC §6: p50 ≈ 34 µs, p99.9 ≈ 184 µs).
//! - `spin`: busy-poll the subscriber. Lowest latency (p50 ≈ 2 µs), burns a core all the time.
//! - `hybrid`: a fixed-rate loop knows when the next sample is due: sleep (absolute
//!   clock_nanosleep) until `margin` before it, then poll; if nothing came within the poll
//!   window fall back to the event wait. Near-spin latency at a fraction of the CPU.

/// How a daemon waits for its peer's sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum WaitMode {
    /// Block in the iceoryx2 Listener until notified (lowest CPU, an OS wake-up per sample).
    Event,
    /// Busy-poll shared memory (lowest latency, one full core).
    Spin,
    /// Sleep until shortly before the sample is due, then poll; fall back to the Listener.
    Hybrid,
}

impl WaitMode {
    pub fn name(self) -> &'static str {
        match self {
            WaitMode::Event => "event",
            WaitMode::Spin => "spin",
            WaitMode::Hybrid => "hybrid",
        }
    }
}

impl std::fmt::Display for WaitMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}
