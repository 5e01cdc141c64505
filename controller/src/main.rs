//! reach-controller: the controller daemon, model training and the in-process simulation.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};

mod compare;
mod plot;
mod run;
mod simulate;
mod train;

#[derive(Debug, Parser)]
#[command(
    name = "reach-controller",
    version,
    about = "reach controller: runs the arm's control law (teacher or learned RBF network), \
             trains models and simulates scenarios in-process."
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

/// Which control law computes the torques.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ControllerArg {
    /// The model-based law of SPEC §2 on the nominal arm (it does not know the payload).
    Teacher,
    /// The learned RBF network from `--model`; adapts on-line when the scenario says `adapt = true`.
    Rbf,
    /// A classical baseline: the teacher's reference motion tracked by a one-parameter
    /// Slotine–Li adaptive law for the tip payload (always adapting).
    SlotineLi,
}

/// The arithmetic of the network's forward pass (`RbfNetwork::set_precision`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ValueEnum)]
pub enum PrecisionArg {
    /// f64 throughout: the default, and the arithmetic of every documented figure.
    #[default]
    F64,
    /// Distances and exp in f32 against f64 weights and sums: 0.56-0.70x the inference cost on a
    /// Zen 1 AVX2 VM, the shipped model's torques within 6.6e-3 Nm of f64's (docs/bench.md).
    F32,
}

impl PrecisionArg {
    pub fn get(self) -> reach_shared::rbf::Precision {
        match self {
            PrecisionArg::F64 => reach_shared::rbf::Precision::F64,
            PrecisionArg::F32 => reach_shared::rbf::Precision::F32,
        }
    }
}

// The command line is parsed once at start-up and matched once: the variants' sizes cost nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Subcommand)]
enum Cmd {
    /// Runs a scenario in-process (plant model + controller, no IPC), deterministic for a seed.
    Simulate(SimulateArgs),
    /// Runs the controller daemon against a reach-plant over iceoryx2.
    Run(run::RunArgs),
    /// Generates teacher training data (SPEC §3) on all cores.
    Generate(train::GenerateArgs),
    /// Fits an ε-SVR per output and writes the merged RBF network (SPEC §7 model file).
    Fit(train::FitArgs),
    /// Generate + fit (+ DAgger rounds) with a recipe, then validate.
    Train(train::TrainArgs),
    /// Runs the frozen network and the teacher on seeded random moves from rest and compares.
    Validate(train::ValidateArgs),
    /// A model's torque error on labelled data by kind of state (move start, moving, at rest).
    Eval(train::eval::EvalArgs),
    /// Draws stick diagrams, tip error and torques of a trajectory log (PNG or SVG).
    Plot(plot::PlotArgs),
    /// Teacher (true/nominal payload), frozen and adaptive network, Slotine-Li side by side on
    /// seeded random moves with 0, 1, 2 kg payloads.
    Compare(compare::CompareArgs),
}

/// Flags of `simulate`.
#[derive(Debug, clap::Args)]
pub struct SimulateArgs {
    /// The control law.
    #[arg(long, value_enum, default_value = "teacher")]
    pub controller: ControllerArg,
    /// Model file (safetensors, SPEC §7); required with `--controller rbf`.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Scenario file (TOML, SPEC §7).
    #[arg(long)]
    pub scenario: PathBuf,
    /// Trajectory log to write (CSV, SPEC §7).
    #[arg(long)]
    pub log: Option<PathBuf>,
    /// Print the per-move results as JSON on stdout instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Standard deviation of Gaussian noise on the measured tip acceleration, m/s².
    #[arg(long, default_value_t = 0.0)]
    pub sensor_noise: f64,
    /// Seed of the sensor noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Give the teacher the true payload of each move (a baseline; default: nominal model).
    #[arg(long)]
    pub teacher_knows_payload: bool,
    /// Arithmetic of the network's forward pass (`--controller rbf`).
    #[arg(long, value_enum, default_value_t = PrecisionArg::F64)]
    pub precision: PrecisionArg,
    #[command(flatten)]
    pub adapt: AdaptArgs,
}

/// Learning rates of the on-line EBP adaptation (used when the scenario says `adapt = true`).
#[derive(Debug, Clone, clap::Args)]
pub struct AdaptArgs {
    /// Learning rate of the output weights and the bias (normalised data).
    #[arg(long, default_value_t = reach_shared::control::AdaptConfig::default().rates.weights)]
    pub eta: f64,
    /// Learning rate of the centers (0 keeps them fixed).
    #[arg(long, default_value_t = reach_shared::control::AdaptConfig::default().rates.centers)]
    pub eta_centers: f64,
    /// Learning rate of γ (0 keeps it fixed).
    #[arg(long, default_value_t = reach_shared::control::AdaptConfig::default().rates.gamma)]
    pub eta_gamma: f64,
    /// Clamp of the normalised EBP error (Huber-like; inf = plain gradient).
    #[arg(long, default_value_t = reach_shared::control::AdaptConfig::default().rates.max_error)]
    pub ebp_max_error: f64,
    /// Learning rate of the bias (default: --eta).
    #[arg(long)]
    pub eta_bias: Option<f64>,
    /// Normalised LMS for the weights: divide --eta by DELTA + Σφ² (see docs/adaptation.md).
    #[arg(long)]
    pub ebp_nlms: Option<f64>,
    /// Cap on the weight step's loop gain η·Σφ²: one value for every joint or three (joints 1,
    /// 2, 3), inf = no cap (default: `control::MAX_GAIN`; see docs/adaptation.md).
    #[arg(long, value_delimiter = ',', value_name = "G[,G2,G3]")]
    pub ebp_max_gain: Option<Vec<f64>>,
}

impl AdaptArgs {
    /// The adaptation these flags ask for, or a message naming the first flag that would make
    /// the EBP step nonsense: rates must be finite and >= 0 (0 switches that part off), the
    /// error clamp and the gain cap > 0 (inf = none), the NLMS δ finite and > 0.
    pub fn config(&self) -> Result<reach_shared::control::AdaptConfig, String> {
        let rate = |flag: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(format!("{flag} {v} must be a finite rate >= 0"))
            }
        };
        // A bound on the step: > 0, and inf switches it off.
        let bound = |flag: &str, v: f64, inf_means: &str| {
            if v > 0.0 {
                Ok(())
            } else {
                Err(format!("{flag} {v} must be > 0 (inf = {inf_means})"))
            }
        };
        rate("--eta", self.eta)?;
        rate("--eta-centers", self.eta_centers)?;
        rate("--eta-gamma", self.eta_gamma)?;
        if let Some(b) = self.eta_bias {
            rate("--eta-bias", b)?;
        }
        bound("--ebp-max-error", self.ebp_max_error, "no clamp")?;
        if let Some(d) = self.ebp_nlms
            && !(d.is_finite() && d > 0.0)
        {
            return Err(format!("--ebp-nlms {d} must be a finite number > 0"));
        }
        let max_gain = match self.ebp_max_gain.as_deref() {
            None => reach_shared::control::MAX_GAIN,
            Some(&[g]) => [g; 3],
            Some(&[a, b, c]) => [a, b, c],
            Some(v) => {
                return Err(format!(
                    "--ebp-max-gain takes one value or three (joints 1, 2, 3), not {}",
                    v.len()
                ));
            }
        };
        for g in max_gain {
            bound("--ebp-max-gain", g, "no cap")?;
        }
        let mut c = reach_shared::control::AdaptConfig::default();
        c.rates.weights = self.eta;
        c.rates.bias = self.eta_bias.unwrap_or(self.eta);
        c.rates.nlms_delta = self.ebp_nlms.or(c.rates.nlms_delta);
        c.rates.centers = self.eta_centers;
        c.rates.gamma = self.eta_gamma;
        c.rates.max_error = self.ebp_max_error;
        c.rates.max_gain = max_gain;
        Ok(c)
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.cmd {
        Cmd::Simulate(a) => simulate::main(a),
        Cmd::Run(a) => run::run(a),
        Cmd::Generate(a) => train::generate_main(a),
        Cmd::Fit(a) => train::fit_main(a),
        Cmd::Train(a) => train::train_main(a),
        Cmd::Validate(a) => train::validate_main(a),
        Cmd::Eval(a) => train::eval::main(a),
        Cmd::Plot(a) => plot::main(a),
        Cmd::Compare(a) => compare::main(a),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Parser)]
    struct Flags {
        #[command(flatten)]
        adapt: AdaptArgs,
    }

    fn parse(args: &[&str]) -> AdaptArgs {
        let mut v = vec!["x"];
        v.extend_from_slice(args);
        Flags::try_parse_from(v).unwrap().adapt
    }

    /// The service's adaptation flags refuse rates that would make the EBP step nonsense
    /// (a negative `--eta` lost the arm with exit 0 before), naming the flag.
    #[test]
    fn adapt_flags_are_checked() {
        assert!(parse(&[]).config().is_ok(), "the defaults");
        let err = |args: &[&str]| parse(args).config().unwrap_err();
        assert!(err(&["--eta=-1"]).starts_with("--eta "));
        assert!(err(&["--eta-bias=nan"]).starts_with("--eta-bias "));
        assert!(err(&["--eta-centers=inf"]).starts_with("--eta-centers "));
        assert!(err(&["--eta-gamma=-1e-6"]).starts_with("--eta-gamma "));
        assert!(err(&["--ebp-max-error=0"]).starts_with("--ebp-max-error "));
        assert!(err(&["--ebp-nlms=-5"]).starts_with("--ebp-nlms "));
        assert!(err(&["--ebp-max-gain=0"]).starts_with("--ebp-max-gain "));
        assert!(err(&["--ebp-max-gain=nan"]).starts_with("--ebp-max-gain "));
        assert!(err(&["--ebp-max-gain=0.2,inf,-1"]).starts_with("--ebp-max-gain "));
        assert!(err(&["--ebp-max-gain=0.2,0.3"]).contains("one value or three"));
        let gain = |args: &[&str]| parse(args).config().unwrap().rates.max_gain;
        assert_eq!(gain(&[]), reach_shared::control::MAX_GAIN);
        assert_eq!(gain(&["--ebp-max-gain", "0.3"]), [0.3; 3]);
        assert_eq!(
            gain(&["--ebp-max-gain", "0.2,inf,inf"]),
            [0.2, f64::INFINITY, f64::INFINITY]
        );
        let inf = parse(&["--ebp-max-error", "inf", "--eta", "0"]);
        assert!(inf.config().is_ok(), "no clamp, and a frozen network");
    }
}
