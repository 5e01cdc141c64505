//! `reach-bench latency` (being built).

use std::process::ExitCode;

/// Flags of `reach-bench latency`.
#[derive(Debug, clap::Args)]
pub struct LatencyArgs {}

pub fn main(_a: LatencyArgs) -> ExitCode {
    eprintln!("reach-bench latency: not built yet");
    ExitCode::from(2)
}
