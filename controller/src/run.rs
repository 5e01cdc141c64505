//! `reach-controller run`: the fixed-rate controller daemon over iceoryx2 (issue 5).

/// Flags of `reach-controller run`.
#[derive(Debug, clap::Args)]
pub struct RunArgs {}

/// Runs the daemon until the plant stops or SIGINT/SIGTERM.
pub fn run(_args: RunArgs) -> std::process::ExitCode {
    eprintln!("reach-controller run: not built yet");
    std::process::ExitCode::from(2)
}
