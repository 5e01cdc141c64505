//! reach-bench: latency and jitter histograms of the reach loop, with baselines in the same run,
//! and soak runs. It drives the binaries as processes, as a user would.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod latency;
mod soak;

#[derive(Debug, Parser)]
#[command(
    name = "reach-bench",
    version,
    about = "Benchmarks of the reach loop: latency/jitter histograms (iceoryx2 event and spin, UDP, \
             in-process baselines) and soak runs of randomized pick-and-place."
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Latency and jitter of the loop over each transport, written as .hgrm, JSON and a PNG plot.
    Latency(latency::LatencyArgs),
    /// Both daemons on randomized pick-and-place without end, adapting; per-cycle figures and a
    /// JSON summary; non-zero exit when a threshold fails.
    Soak(soak::SoakArgs),
}

fn main() -> ExitCode {
    match Cli::parse().cmd {
        Cmd::Latency(a) => latency::main(a),
        Cmd::Soak(a) => soak::main(a),
    }
}
