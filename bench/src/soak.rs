//! `reach-bench soak` (being built).

use std::process::ExitCode;

/// Flags of `reach-bench soak`.
#[derive(Debug, clap::Args)]
pub struct SoakArgs {}

pub fn main(_a: SoakArgs) -> ExitCode {
    eprintln!("reach-bench soak: not built yet");
    ExitCode::from(2)
}
