//! Training: data generation, the ε-SVR fit, closed-loop validation and DAgger rounds.

pub mod data;
pub mod eval;
pub mod fit;
pub mod validate;

use std::collections::HashMap;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::ValueEnum;
use reach_shared::model::Model;
use reach_shared::rbf::{InputFrame, YawScale};

use data::{Dataset, GenConfig};
use fit::FitConfig;

/// `generate`: teacher data on the nominal arm.
#[derive(Debug, clap::Args)]
pub struct GenerateArgs {
    /// Number of (x, τ) samples.
    #[arg(long, default_value_t = 1_000_000)]
    pub samples: usize,
    /// Seed; the output is the same for a seed whatever the thread count.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output file: `.csv` (columns q1..q3,qd1..qd3,e1..e3,damping,tau1..tau3) or `.bin` (binary).
    #[arg(long)]
    pub out: PathBuf,
    /// Record one control sample in this many (1 = every sample, the paper's procedure).
    #[arg(long, default_value_t = 1)]
    pub stride: usize,
    /// Probability that a move starts at rest at a fresh random point.
    #[arg(long, default_value_t = 0.0)]
    pub fresh_start: f64,
    /// Hide the progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// `fit`: an ε-SVR per output, merged into one RBF network.
#[derive(Debug, clap::Args)]
pub struct FitArgs {
    /// Data file from `generate` (`.csv` or `.bin`).
    #[arg(long)]
    pub data: PathBuf,
    /// Number of samples drawn at random (seeded) from the data for training.
    #[arg(long, default_value_t = 10_000)]
    pub train_size: usize,
    /// Kernel width γ on z-scored inputs.
    #[arg(long, default_value_t = 0.1)]
    pub gamma: f64,
    /// ε of the insensitive tube, on z-scored outputs.
    #[arg(long, default_value_t = 0.01)]
    pub epsilon: f64,
    /// ε for the rows near the end of a move (tip error below 1 cm); default: --epsilon.
    #[arg(long)]
    pub epsilon_end: Option<f64>,
    /// The ε-tube per joint in Nm instead of --epsilon (three values: --epsilon-nm 0.03,0.06,0.01).
    #[arg(long, value_delimiter = ',')]
    pub epsilon_nm: Option<Vec<f64>>,
    /// A factor (> 0) on the tube of the rows near the end of a move (tip error below 1 cm),
    /// with --epsilon or --epsilon-nm; 0.5 fits the static states twice as tightly.
    #[arg(long)]
    pub end_tube: Option<f64>,
    /// The box constraint C (> 0) of the rows near the end of a move (tip error below 1 cm)
    /// instead of --c.
    #[arg(long)]
    pub end_c: Option<f64>,
    /// The box constraint C (> 0) of the rows whose tip is within 0.2 m of the yaw axis
    /// instead of --c (and of --end-c, where a row is near both).
    #[arg(long)]
    pub axis_c: Option<f64>,
    /// A weight (> 0) per input column on the z-scored inputs, ten values in the order
    /// q1,q2,q3,qd1,qd2,qd3,e1,e2,e3,damping: the kernel's inverse length scale per input
    /// (1 = plain z-scores).
    #[arg(long, value_delimiter = ',')]
    pub input_weights: Option<Vec<f64>>,
    /// The frame the network sees the tip error in: `world` (SPEC §3 as written) or `arm` (the
    /// error turned by −q1 and q1 dropped; model format version 2).
    #[arg(long, value_parser = frame_arg(), default_value = "world")]
    pub input_frame: InputFrame,
    /// Fit the yaw torque over the nominal arm's yaw-inertia factor (max(H11, 0.02 kg m²) /
    /// 0.5 kg m²)^POWER, POWER in (0, 2]: the model multiplies it back (format version 3). A
    /// study option (docs/learning.md); absent: plain τ1.
    #[arg(long, value_name = "POWER")]
    pub yaw_scale: Option<f64>,
    /// Box constraint C of the SVR.
    #[arg(long, default_value_t = 100.0)]
    pub c: f64,
    /// Seed of the random pick.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output model (safetensors, SPEC §7).
    #[arg(long)]
    pub out: PathBuf,
    /// Samples held out (not trained on) for the RMSE figure.
    #[arg(long, default_value_t = 20_000)]
    pub holdout: usize,
}

/// Shipped training recipes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Recipe {
    /// The shipped default (see docs/learning.md).
    Default,
    /// The paper: about 1M samples recorded at every control sample, 10k random picks, γ = 0.1.
    Paper,
}

/// `train`: generate + fit (+ DAgger) with a recipe.
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    #[arg(long, value_enum, default_value = "default")]
    pub recipe: Recipe,
    /// Output model.
    #[arg(long, default_value = "models/default.safetensors")]
    pub out: PathBuf,
    /// Seed of everything (data, picks, DAgger moves).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Validate on this many seeded random moves from rest after training (0: skip).
    #[arg(long, default_value_t = 24)]
    pub validate: usize,
    /// Hide the progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Also write the model of every fit to DIR/round-K.safetensors (K = the DAgger rounds
    /// behind it, 0 = the base fit): the bytes a run with the same flags but `--dagger-rounds K`
    /// writes when it keeps its last fit (as it always does with `--keep-best 0
    /// --keep-best-cross 0`; the file records the `--keep-best` counts), so one run gives a
    /// study of the round count.
    #[arg(long, value_name = "DIR")]
    pub save_rounds: Option<std::path::PathBuf>,
    /// Overrides of the recipe, for studies (see docs/learning.md).
    #[command(flatten)]
    pub over: Overrides,
}

/// Recipe overrides.
#[derive(Debug, Default, clap::Args)]
pub struct Overrides {
    /// Samples generated.
    #[arg(long)]
    pub samples: Option<usize>,
    /// Record one control sample in this many.
    #[arg(long)]
    pub stride: Option<usize>,
    /// Probability of a fresh rest start per move.
    #[arg(long)]
    pub fresh_start: Option<f64>,
    /// Torque disturbance σ (Nm) during generation (labels stay clean).
    #[arg(long)]
    pub perturb: Option<f64>,
    /// Samples fitted.
    #[arg(long)]
    pub train_size: Option<usize>,
    #[arg(long)]
    pub gamma: Option<f64>,
    /// ε relative to each output's spread; replaces the recipe's tubes in Nm.
    #[arg(long)]
    pub epsilon: Option<f64>,
    #[arg(long)]
    pub c: Option<f64>,
    /// ε for train rows near the end of a move (tip error below 1 cm); replaces the recipe's
    /// tubes in Nm.
    #[arg(long)]
    pub epsilon_end: Option<f64>,
    /// The ε-tube per joint in Nm instead of --epsilon (three values: --epsilon-nm 0.03,0.06,0.01).
    #[arg(long, value_delimiter = ',')]
    pub epsilon_nm: Option<Vec<f64>>,
    /// A factor (> 0) on every fit's tube for the rows near the end of a move (tip error below
    /// 1 cm); 1 = the tube of the other rows.
    #[arg(long)]
    pub end_tube: Option<f64>,
    /// The box constraint C (> 0) of every fit's rows near the end of a move (tip error below
    /// 1 cm) instead of --c.
    #[arg(long)]
    pub end_c: Option<f64>,
    /// The box constraint C (> 0) of every fit's rows whose tip is within 0.2 m of the yaw
    /// axis instead of --c (and of --end-c, where a row is near both).
    #[arg(long)]
    pub axis_c: Option<f64>,
    /// A weight (> 0) per input column on every fit's z-scored inputs, ten values in the order
    /// q1,q2,q3,qd1,qd2,qd3,e1,e2,e3,damping (1 = plain z-scores).
    #[arg(long, value_delimiter = ',')]
    pub input_weights: Option<Vec<f64>>,
    /// The frame every fit's network sees the tip error in: `world` (SPEC §3 as written) or
    /// `arm` (the error turned by −q1 and q1 dropped; model format version 2); default: the
    /// recipe's.
    #[arg(long, value_parser = frame_arg())]
    pub input_frame: Option<InputFrame>,
    /// Every fit's yaw torque over the nominal arm's yaw-inertia factor (max(H11, 0.02 kg m²) /
    /// 0.5 kg m²)^POWER, POWER in (0, 2] (model format version 3; a study option, off in every
    /// recipe: docs/learning.md).
    #[arg(long, value_name = "POWER")]
    pub yaw_scale: Option<f64>,
    /// DAgger rounds, moves per round, and recording stride.
    #[arg(long)]
    pub dagger_rounds: Option<usize>,
    #[arg(long)]
    pub dagger_moves: Option<usize>,
    #[arg(long)]
    pub dagger_stride: Option<usize>,
    /// Extra DAgger moves per round longer than 0.8 m.
    #[arg(long)]
    pub dagger_long: Option<usize>,
    /// Extra DAgger moves per round longer than 0.8 m that start near the yaw axis (within
    /// 0.3 m of it, at least 0.4 m above or below the shoulder).
    #[arg(long)]
    pub dagger_axis: Option<usize>,
    /// Extra DAgger moves per round whose straight line passes near the yaw axis (within
    /// `--cross-rho`, 0.15 m in the shipped recipe).
    #[arg(long)]
    pub dagger_cross: Option<usize>,
    /// Extra DAgger moves per round whose straight line passes near the yaw axis but outside
    /// the cross moves' band: farther than `--cross-rho` from it and within 0.25 m (0 = none).
    #[arg(long)]
    pub dagger_near: Option<usize>,
    /// Extra DAgger moves per round with a random payload (0–2 kg), the network adapting.
    #[arg(long)]
    pub dagger_payload: Option<usize>,
    /// Joint speed (rad/s) that ends a DAgger episode.
    #[arg(long)]
    pub dagger_max_speed: Option<f64>,
    /// EBP rate on weights and bias of the loaded, adapting DAgger moves.
    #[arg(long)]
    pub dagger_eta: Option<f64>,
    /// Each loaded DAgger move goes on with a release: a free reach to a random target with the
    /// payload dropped while the network is still adapted to it.
    #[arg(long)]
    pub dagger_release: bool,
    /// Draw each refit's visited states with a weight count^(−ALPHA) by how crowded their
    /// neighbourhood is (0: uniform; 1: every occupied cell about equally; the shipped recipe:
    /// 0.25).
    #[arg(long)]
    pub dagger_spread: Option<f64>,
    /// The share (0–1) of each refit's visited states drawn from those near the end of a move
    /// (tip error below 1 cm), instead of their share of the visited states.
    #[arg(long)]
    pub dagger_end_share: Option<f64>,
    /// Train rows per fit drawn from the first 0.2 s of moves from rest (0 = none).
    #[arg(long)]
    pub starts: Option<usize>,
    /// Train rows per fit drawn from the teacher's own moves across the yaw axis (their line
    /// within `--cross-rho` of it, 0.15 m in the shipped recipe), in place of as many base rows
    /// (0 = none).
    #[arg(long)]
    pub base_cross: Option<usize>,
    /// Train rows per fit drawn from the teacher's first 0.2 s of moves from rest that start
    /// within 0.35 m of the yaw axis (any target), in place of as many base rows (0 = none;
    /// the shipped recipe: 1000).
    #[arg(long)]
    pub axis_starts: Option<usize>,
    /// How near the yaw axis (m) the lines of the recipe's moves across it pass: the DAgger
    /// moves of `--dagger-cross` and the teacher's moves of `--base-cross` (the shipped recipe:
    /// 0.15, the cross set's; the selection moves of `--keep-best-cross` keep 0.15).
    #[arg(long)]
    pub cross_rho: Option<f64>,
    /// Screen every fit (the base fit and each round's refit) on this many seeded moves from
    /// rest of the recipe's own (seed + 7000, not a documented screen's) and keep the best: the
    /// fewest arms lost, then the most moves that meet every per-move goal, then the earliest
    /// fit (0 with `--keep-best-cross 0`: keep the last fit). The default recipe's: 1000.
    #[arg(long)]
    pub keep_best: Option<usize>,
    /// Add this many seeded moves of the cross set (their line within 0.15 m of the yaw axis,
    /// by the same seed) to the selection moves of `--keep-best`, where the arms are lost about
    /// five times as often as on random moves. The default recipe's: 300.
    #[arg(long)]
    pub keep_best_cross: Option<usize>,
    /// Where every fit's output normalisation (and so its ε-tube in Nm) comes from.
    #[arg(long, value_enum)]
    pub output_scale: Option<OutputScale>,
    /// Each fit's kernel row cache, MiB (default 2048; the default `train` recipe caches its
    /// whole kernel). It sets the speed only: the model's bytes do not depend on it. A full
    /// kernel of N train rows takes N² × 4 bytes (30k rows: 3433 MiB).
    #[arg(long)]
    pub cache_mb: Option<usize>,
}

/// The output normalisation of a recipe's fits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum OutputScale {
    /// Each fit's own train set (the shipped recipe).
    Train,
    /// The base picks of the first fit, kept for every DAgger refit: the DAgger states' larger
    /// torques no longer widen the tube (in Nm) that the static fit at rest may fill.
    Base,
}

impl Overrides {
    pub fn apply(&self, rc: &mut RecipeConfig) {
        let g = &mut rc.generation;
        g.samples = self.samples.unwrap_or(g.samples);
        g.stride = self.stride.unwrap_or(g.stride);
        g.fresh_start = self.fresh_start.unwrap_or(g.fresh_start);
        g.perturb = self.perturb.unwrap_or(g.perturb);
        let f = &mut rc.fit;
        f.train_size = self.train_size.unwrap_or(f.train_size);
        f.gamma = self.gamma.unwrap_or(f.gamma);
        f.epsilon = self.epsilon.unwrap_or(f.epsilon);
        f.c = self.c.unwrap_or(f.c);
        f.epsilon_end = self.epsilon_end.or(f.epsilon_end);
        f.end_tube = self.end_tube.or(f.end_tube);
        f.end_c = self.end_c.or(f.end_c);
        f.axis_c = self.axis_c.or(f.axis_c);
        f.cache_mb = self.cache_mb.unwrap_or(f.cache_mb);
        // A relative ε given on the command line replaces the recipe's tubes in Nm (the two
        // cannot be combined); an explicit --epsilon-nm is set by train_main from
        // check_epsilon_nm's checked tubes.
        if self.epsilon.is_some() || self.epsilon_end.is_some() {
            f.epsilon_nm = None;
        }
        rc.dagger_rounds = self.dagger_rounds.unwrap_or(rc.dagger_rounds);
        rc.dagger_moves = self.dagger_moves.unwrap_or(rc.dagger_moves);
        rc.dagger_stride = self.dagger_stride.unwrap_or(rc.dagger_stride);
        rc.dagger_long = self.dagger_long.unwrap_or(rc.dagger_long);
        rc.dagger_axis = self.dagger_axis.unwrap_or(rc.dagger_axis);
        rc.dagger_cross = self.dagger_cross.unwrap_or(rc.dagger_cross);
        rc.dagger_near = self.dagger_near.unwrap_or(rc.dagger_near);
        rc.dagger_payload = self.dagger_payload.unwrap_or(rc.dagger_payload);
        rc.dagger_max_speed = self.dagger_max_speed.unwrap_or(rc.dagger_max_speed);
        rc.dagger_eta = self.dagger_eta.unwrap_or(rc.dagger_eta);
        rc.dagger_release |= self.dagger_release;
        rc.dagger_spread = self.dagger_spread.unwrap_or(rc.dagger_spread);
        rc.dagger_end_share = self.dagger_end_share.or(rc.dagger_end_share);
        rc.starts = self.starts.unwrap_or(rc.starts);
        rc.base_cross = self.base_cross.unwrap_or(rc.base_cross);
        rc.cross_rho = self.cross_rho.unwrap_or(rc.cross_rho);
        rc.axis_starts = self.axis_starts.unwrap_or(rc.axis_starts);
        rc.keep_best = self.keep_best.unwrap_or(rc.keep_best);
        rc.keep_best_cross = self.keep_best_cross.unwrap_or(rc.keep_best_cross);
        rc.output_scale = self.output_scale.unwrap_or(rc.output_scale);
    }
}

/// `validate`: the frozen network against the teacher on seeded random moves from rest.
#[derive(Debug, clap::Args)]
pub struct ValidateArgs {
    #[arg(long)]
    pub model: PathBuf,
    /// Number of moves.
    #[arg(long, default_value_t = 24)]
    pub moves: usize,
    /// Seed of the moves (the documented validation set is seed 2024).
    #[arg(long, default_value_t = 2024)]
    pub seed: u64,
    /// Payload carried (kg) during the moves; the network is not told.
    #[arg(long, default_value_t = 0.0)]
    pub payload: f64,
    /// Which moves: `random` (anywhere in the workspace), `long` (longer than 0.8 m), `axis`
    /// (long, from rest near the yaw axis: where R8e lost its hour-soak moves 510 and 741) or
    /// `cross` (the straight line passes within 0.15 m of the yaw axis).
    #[arg(long, value_enum, default_value_t = validate::MoveSet::Random)]
    pub set: validate::MoveSet,
    /// Arithmetic of the network's forward pass.
    #[arg(long, value_enum, default_value_t = crate::PrecisionArg::F64)]
    pub precision: crate::PrecisionArg,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// A recipe's settings.
#[derive(Debug, Clone)]
pub struct RecipeConfig {
    pub generation: GenConfig,
    pub fit: FitConfig,
    /// DAgger rounds: moves per round and recording stride.
    pub dagger_rounds: usize,
    pub dagger_moves: usize,
    pub dagger_stride: usize,
    /// Extra long moves (> 0.8 m) per DAgger round.
    pub dagger_long: usize,
    /// Extra long moves per DAgger round from rest near the yaw axis.
    pub dagger_axis: usize,
    /// Extra moves per DAgger round whose line passes near the yaw axis.
    pub dagger_cross: usize,
    /// Extra moves per DAgger round whose line passes between `cross_rho` and
    /// [`validate::NEAR_RHO_M`] from the yaw axis.
    pub dagger_near: usize,
    /// Extra moves per DAgger round with a random payload, adapting.
    pub dagger_payload: usize,
    /// Joint speed (rad/s) that ends a DAgger episode.
    pub dagger_max_speed: f64,
    /// EBP rate on weights and bias of the loaded DAgger moves.
    pub dagger_eta: f64,
    /// Each loaded DAgger move goes on with a release (a free reach with the payload dropped).
    pub dagger_release: bool,
    /// The weight exponent of the refits' draw of visited states ([`fit::pick_spread`]; 0 =
    /// uniform).
    pub dagger_spread: f64,
    /// The share of the refits' visited draw taken from the rows near the end
    /// ([`fit::pick_spread`]; `None`: their share of the visited states).
    pub dagger_end_share: Option<f64>,
    /// Train rows per fit drawn from the first [`START_WINDOW_S`] of moves from rest (see
    /// [`start_pool_config`]); 0 = none.
    pub starts: usize,
    /// Train rows per fit drawn from the teacher's moves across the yaw axis (see
    /// [`cross_pool_moves`]), in the base part; 0 = none.
    pub base_cross: usize,
    /// How near the yaw axis the lines of the DAgger cross moves and of the cross pool pass, m.
    pub cross_rho: f64,
    /// Train rows per fit drawn from the teacher's starts near the yaw axis (see
    /// [`axis_start_pool`]), in the base part; 0 = none.
    pub axis_starts: usize,
    /// Selection moves per fit ([`keep_best_moves`]); 0 = the last fit is the recipe's model.
    pub keep_best: usize,
    /// Selection moves of the cross set per fit, added to `keep_best`'s.
    pub keep_best_cross: usize,
    /// Where the fits' output normalisation comes from.
    pub output_scale: OutputScale,
}

/// The part of a move from rest that the start pool covers, s.
pub const START_WINDOW_S: f64 = 0.2;

/// The start pool: the teacher's first [`START_WINDOW_S`] of moves from rest at a fresh random
/// workspace point to a random target (every 10th sample, random phase), 20 rows per move.
///
/// Why: in the paper's data a move's start (q̇ ≈ 0 with a large e) is one sample in a few
/// thousand, so a uniform pick of 20k rows holds a few dozen of them, and the shipped network's
/// torque error there was 8–10 Nm RMS (0.1–0.2 Nm mid-move; docs/learning.md). Those first
/// milliseconds set the direction the arm leaves in.
pub fn start_pool_config(starts: usize, seed: u64) -> GenConfig {
    GenConfig {
        samples: 100 * starts,
        seed: seed.wrapping_add(5000),
        stride: 10,
        fresh_start: 1.0,
        max_move_s: START_WINDOW_S,
        ..GenConfig::default()
    }
}

/// Moves of the cross pool that `k` base-cross rows per fit are drawn from: the teacher's
/// moves across the yaw axis ([`validate::teacher_cross`], every [`CROSS_POOL_STRIDE`]th state),
/// one move for every ten rows a fit draws (at k = 2000 the pool holds 26 moving rows for each
/// row drawn, so the fits draw different rows).
pub fn cross_pool_moves(k: usize) -> usize {
    k.div_ceil(10)
}

/// Recording stride of the cross pool.
pub const CROSS_POOL_STRIDE: usize = 10;

/// The cross pool of `k` base-cross rows per fit (`--base-cross`): the moving rows (tip error
/// at least [`fit::END_RADIUS_M`]) of the teacher's [`cross_pool_moves`] moves across the yaw
/// axis (their line within `rho` m of it), every [`CROSS_POOL_STRIDE`]th state. Measured at
/// k = 2000: 200 moves, 51 876 of their 112 282 rows moving (the settle at the end is what the
/// base data are full of already).
pub fn cross_pool(k: usize, seed: u64, rho: f64) -> Dataset {
    let all = validate::teacher_cross(
        seed.wrapping_add(6000),
        cross_pool_moves(k),
        CROSS_POOL_STRIDE,
        rho,
    );
    let moving: Vec<usize> = (0..all.len())
        .filter(|&i| !fit::near_end(&all.row(i).0))
        .collect();
    all.select(&moving)
}

/// Moves of the axis-start pool that `k` axis-start rows per fit are drawn from: one for every
/// two rows (each gives 20, so the pool holds ten rows for each row a fit draws).
pub fn axis_start_pool_moves(k: usize) -> usize {
    k.div_ceil(2)
}

/// The axis-start pool of `k` rows per fit (`--axis-starts`): the teacher's first
/// [`START_WINDOW_S`] of [`axis_start_pool_moves`] moves from rest near the yaw axis
/// ([`validate::teacher_axis_starts`], every 10th state: 20 rows per move), by the recipe's
/// seed + 8000.
pub fn axis_start_pool(k: usize, seed: u64) -> Dataset {
    validate::teacher_axis_starts(
        seed.wrapping_add(8000),
        axis_start_pool_moves(k),
        START_WINDOW_S,
        10,
    )
}

/// The selection moves of `--keep-best k --keep-best-cross x`: `k` seeded moves from rest drawn
/// as the documented screens draw theirs ([`validate::random_moves`]) and `x` of the cross set
/// ([`validate::cross_moves`]), both by the recipe's seed + 7000, which none of the documented
/// screens (seeds 7, 555, 777–780, 901, 2024) uses.
pub fn keep_best_moves(k: usize, x: usize, seed: u64) -> Vec<reach_shared::scenario::Scenario> {
    let seed = seed.wrapping_add(7000);
    let mut moves = validate::random_moves(seed, k, 0.0, 15.0);
    moves.extend(validate::cross_moves(seed, x, 0.0, 15.0));
    moves
}

/// How a fit did on the selection moves: ordered so that the better fit is the smaller key
/// (fewer arms lost, then more moves that meet every goal; the caller keeps the earlier fit of
/// two equal ones).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct Selection {
    pub lost: usize,
    pub missed: usize,
}

impl Selection {
    pub fn of(s: &validate::Summary) -> Self {
        Self {
            lost: s.lost,
            missed: s.moves - s.every_goal_met,
        }
    }
}

/// Train rows per fit of the default recipe (R13: 30k; docs/learning.md).
const DEFAULT_TRAIN_SIZE: usize = 30_000;

/// MiB of kernel row cache that hold the whole kernel of `n` train rows (n rows of n f32).
const fn full_kernel_mib(n: usize) -> usize {
    (n * n * std::mem::size_of::<f32>()).div_ceil(1 << 20)
}

/// The shipped recipe's weights on the z-scored inputs (q1, q2, q3, q̇1..3, e1..3, C), chosen on
/// 5k-row fits by held-out RMSE and the static end error (docs/learning.md, R12): the torque
/// bends with the pitch joints (gravity, inertia, the Jacobian's inverse) and with the yaw only
/// through the tip error's direction, and it is nearly linear in the speeds and the tip error.
pub const DEFAULT_INPUT_WEIGHTS: [f64; reach_shared::rbf::DIM] =
    [2.0, 3.0, 2.5, 0.7, 0.7, 0.7, 0.5, 0.5, 0.5, 1.0];

pub fn recipe(r: Recipe, seed: u64) -> RecipeConfig {
    match r {
        Recipe::Paper => RecipeConfig {
            generation: GenConfig {
                samples: 1_000_000,
                seed,
                stride: 1,
                ..GenConfig::default()
            },
            fit: FitConfig {
                train_size: 10_000,
                gamma: 0.1,
                seed,
                ..FitConfig::default()
            },
            dagger_rounds: 0,
            dagger_moves: 0,
            dagger_stride: 1,
            dagger_long: 0,
            dagger_axis: 0,
            dagger_cross: 0,
            dagger_near: 0,
            dagger_payload: 0,
            dagger_max_speed: 10.0,
            dagger_eta: validate::DAGGER_ETA,
            dagger_release: false,
            dagger_spread: 0.0,
            dagger_end_share: None,
            starts: 0,
            base_cross: 0,
            cross_rho: validate::CROSS_RHO_M,
            axis_starts: 0,
            keep_best: 0,
            keep_best_cross: 0,
            output_scale: OutputScale::Train,
        },
        // The shipped recipe (docs/learning.md, variant R13): samples spread over 25× more moves
        // than the paper's, wide kernels (γ = 0.02) on 30k picks, and four DAgger rounds with
        // 200 extra long moves each (the ones the network lost) and 200 moves carrying 0–2 kg
        // with the network adapting (variant J), episodes cut at the protective-stop speed
        // (20 rad/s) rather than at 10 rad/s, where the lost moves went. The ε-tubes are fixed
        // in Nm per joint (R3/R8): about J's final tubes for joints 1 and 2, a 3× narrower one
        // for the elbow, whose error dominated the frozen end error. Each refit draws its
        // visited states spread over the input space (`fit::pick_spread`, A = 0.25): R8e's
        // recipe with that draw at A = 0.5 stopped no arm in the four in-process soak hours
        // that R8e's stopped 10 times in, at round 6 (R10), but ended less accurately frozen;
        // at A = 0.25 (R11) the end is R8e's again and the paths R10's. R12 weighs
        // the z-scored inputs (`FitConfig::input_weights`): the kernel is 2–3× narrower in the
        // joint angles and 1.4–2× wider in the speeds and the tip error, which halves the
        // centers and cuts the held-out RMSE 2–3× on the base fit; paths more than 10 mm off
        // the line fell from 27 % to 4 % of the 1000-move screens. R13 fits 30k picks
        // instead of 20k and stops at four rounds: on the screens its round 4 ends fewer moves
        // above 1 mm and off the line than R12 or its own fifth round (docs/learning.md).
        // R14 fits in the arm's frame (`InputFrame::Arm`: the tip error turned by
        // −q1, q1 dropped), so that every yaw angle shares its centers, and stops at three
        // rounds: 24 % fewer misses of the per-move goals on the screens than R13, with 27 %
        // fewer centers, and its round 3 screened better than its round 4 (docs/learning.md).
        // R15 adds 200 moves across the yaw axis to every DAgger round
        // (`dagger_cross`; in the world frame they thinned the rest of the model, in the arm
        // frame they no longer do) and stops at four rounds: 119 misses of the per-move goals
        // on the screens against R14's 149, 20 moves above 1 mm against 44 (docs/learning.md).
        // R16 puts 2000 rows of the teacher's own moves across the axis in every fit's base
        // part (`base_cross`, [`cross_pool`]) and stops at two rounds: no arm lost frozen in
        // the 4300 moves of the screens and the two sets (R15: 12), 117 misses of the
        // per-move goals on the screens (R15: 119); its rounds 3 and 4 met more goals (105,
        // 112 misses) but lost 10 and 12 arms (docs/learning.md).
        // R17 puts 8000 such rows in every fit's base part (of a refit's 10 000,
        // of the base fit's 30 000) and keeps round 2: 87 misses of the per-move goals
        // on the screens (R16: 117), 6 moves above 1 mm (R16: 29), 3 arms lost frozen in the
        // 4300 moves (R16: none; two of them on moves where the teacher itself peaks at 17.8
        // and 20.0 rad/s). 4000 rows (round 3) met fewer goals and lost as many; its own
        // round 3 lost 6 arms in the 300 moves of seed 555 and the cross set alone
        // (docs/learning.md). Since session 36 the recipe runs three rounds and keeps the
        // best fit on 1000 + 300 selection moves of its own (`keep_best`, seed 7001, which no
        // documented screen uses) instead of stopping where the screens said: on R16's run
        // and on R17's it keeps round 2 (R17's: 2 arms lost of 1300 against round 3's 11),
        // so the network of that recipe is R17's, tensor for tensor, and only the metadata
        // differs. R18 (shipped, session 38) puts 1000 rows of the teacher's first 0.2 s of
        // moves from rest near the yaw axis in every fit's base part (`axis_starts`, in place
        // of 1000 of the paper's rows; [`axis_start_pool`]), where two thirds of R17's misses
        // started, and runs four rounds; its selection keeps round 4 (1 arm lost of 1300,
        // 1250 meeting every goal; round 5 of a five-round run lost 4). On the four 1000-move
        // screens 3941 moves meet every goal (R17: 3913), 35 paths leave the line by more than
        // 10 mm (R17: 71), 2 arms are lost, both on moves where the teacher itself peaks at
        // 17.8 and 20.0 rad/s (R17: 2), and 17 moves overshoot by 0.5–1.0 mm (R17: 7)
        // (docs/learning.md).
        Recipe::Default => RecipeConfig {
            generation: GenConfig {
                samples: 1_000_000,
                seed,
                stride: 25,
                ..GenConfig::default()
            },
            fit: FitConfig {
                train_size: DEFAULT_TRAIN_SIZE,
                gamma: 0.02,
                epsilon: 0.005,
                c: 100.0,
                seed,
                epsilon_nm: Some([0.030, 0.063, 0.010]),
                input_weights: Some(DEFAULT_INPUT_WEIGHTS),
                input_frame: InputFrame::Arm,
                // The whole kernel (3434 MiB at 30k rows) is cached: speed only, the result is
                // the same at any cache size.
                cache_mb: full_kernel_mib(DEFAULT_TRAIN_SIZE),
                ..FitConfig::default()
            },
            dagger_rounds: 4,
            dagger_moves: 600,
            dagger_stride: 20,
            dagger_long: 200,
            dagger_axis: 0,
            dagger_cross: 200,
            dagger_near: 0,
            dagger_payload: 200,
            dagger_max_speed: 20.0,
            dagger_eta: validate::DAGGER_ETA,
            dagger_release: false,
            dagger_spread: 0.25,
            dagger_end_share: None,
            // `--starts 2000` (variant K) fits the first 0.2 s of moves better but lost more
            // arms frozen on fresh seeded moves (docs/learning.md), so it stays off.
            starts: 0,
            base_cross: 8000,
            cross_rho: validate::CROSS_RHO_M,
            axis_starts: 1000,
            keep_best: 1000,
            keep_best_cross: 300,
            output_scale: OutputScale::Train,
        },
    }
}

fn fail(msg: impl std::fmt::Display) -> ExitCode {
    eprintln!("error: {msg}");
    ExitCode::from(2)
}

/// `--epsilon-end` of `fit` and `train`: absent, or a finite number ≥ 0.
fn check_epsilon_end(e: Option<f64>) -> Result<(), ExitCode> {
    match e {
        Some(e) if !(e >= 0.0 && e.is_finite()) => {
            Err(fail("--epsilon-end must be a finite number >= 0"))
        }
        _ => Ok(()),
    }
}

/// `--end-tube` of `fit` and `train`: absent, or a finite factor > 0, and not with
/// `--epsilon-end` (both set the tube of the rows near the end).
fn check_end_tube(k: Option<f64>, end: Option<f64>) -> Result<(), ExitCode> {
    match k {
        Some(k) if !(k > 0.0 && k.is_finite()) => {
            Err(fail("--end-tube must be a finite factor > 0"))
        }
        Some(_) if end.is_some() => Err(fail("--end-tube and --epsilon-end cannot be combined")),
        _ => Ok(()),
    }
}

/// `--end-c` (or, named so, `--axis-c`) of `fit` and `train`: absent, or a finite C > 0, and
/// not with `--epsilon-end` or `--end-tube` (a per-row box or a per-row tube, not both).
fn check_row_c(
    name: &str,
    c: Option<f64>,
    end: Option<f64>,
    tube: Option<f64>,
) -> Result<(), ExitCode> {
    match c {
        Some(c) if !(c > 0.0 && c.is_finite()) => {
            Err(fail(format!("{name} must be a finite C > 0")))
        }
        Some(_) if end.is_some() || tube.is_some() => Err(fail(format!(
            "{name} cannot be combined with --epsilon-end or --end-tube"
        ))),
        _ => Ok(()),
    }
}

/// `--end-c` and `--axis-c` of `fit` and `train` ([`check_row_c`] each, under its own name).
fn check_row_boxes(
    end_c: Option<f64>,
    axis_c: Option<f64>,
    end: Option<f64>,
    tube: Option<f64>,
) -> Result<(), ExitCode> {
    check_row_c("--end-c", end_c, end, tube)?;
    check_row_c("--axis-c", axis_c, end, tube)
}

/// `--dagger-eta` (a finite rate >= 0; 0 freezes the loaded DAgger moves),
/// `--dagger-max-speed` (a finite speed > 0), `--dagger-spread` and `--dagger-end-share` (each
/// from 0 to 1) and `--cross-rho` (0.02 to 1 m) of `train`.
fn check_dagger(o: &Overrides) -> Result<(), ExitCode> {
    if o.dagger_eta.is_some_and(|e| !(e >= 0.0 && e.is_finite())) {
        return Err(fail("--dagger-eta must be a finite number >= 0"));
    }
    // Below a few cm the draw of moves whose line passes that near the axis gets slow.
    if o.cross_rho.is_some_and(|r| !(0.02..=1.0).contains(&r)) {
        return Err(fail(
            "--cross-rho must be a distance from 0.02 to 1 (m) from the yaw axis",
        ));
    }
    // The near band lies beyond the cross moves' distance: none is left past its outer edge.
    if o.dagger_near.is_some_and(|n| n > 0)
        && o.cross_rho.unwrap_or(validate::CROSS_RHO_M) >= validate::NEAR_RHO_M
    {
        return Err(fail(format!(
            "--dagger-near needs --cross-rho below {} (m): the near band lies between the two",
            validate::NEAR_RHO_M
        )));
    }
    if o.dagger_max_speed
        .is_some_and(|v| !(v > 0.0 && v.is_finite()))
    {
        return Err(fail(
            "--dagger-max-speed must be a finite speed > 0 (rad/s)",
        ));
    }
    for (name, v) in [
        ("--dagger-spread", o.dagger_spread),
        ("--dagger-end-share", o.dagger_end_share),
    ] {
        if v.is_some_and(|a| !(0.0..=1.0).contains(&a)) {
            return Err(fail(format!("{name} must be a number from 0 to 1")));
        }
    }
    Ok(())
}

/// `--input-frame` of `fit` and `train`: the names of [`InputFrame`] (its metadata values).
fn frame_arg() -> impl clap::builder::TypedValueParser<Value = InputFrame> {
    use clap::builder::TypedValueParser;
    clap::builder::PossibleValuesParser::new(InputFrame::ALL.map(InputFrame::name))
        .map(|s| InputFrame::from_name(&s).expect("one of the possible values"))
}

/// `--input-weights` of `fit` and `train`: absent, or ten finite numbers > 0; returns them.
fn check_input_weights(
    w: Option<&[f64]>,
) -> Result<Option<[f64; reach_shared::rbf::DIM]>, ExitCode> {
    use reach_shared::rbf::DIM;
    // The input columns are the data file's first DIM columns.
    let columns = || data::HEADER.split(',').take(DIM);
    let Some(v) = w else { return Ok(None) };
    let Ok(t) = <[f64; DIM]>::try_from(v) else {
        return Err(fail(format!(
            "--input-weights takes {DIM} values ({}), not {}",
            columns().collect::<Vec<_>>().join(","),
            v.len()
        )));
    };
    if let Some(i) = t.iter().position(|x| !(x.is_finite() && *x > 0.0)) {
        let name = columns().nth(i).unwrap_or("?");
        return Err(fail(format!(
            "--input-weights: the weight of {name} is {}, must be a finite number > 0",
            t[i]
        )));
    }
    Ok(Some(t))
}

/// `--yaw-scale` of `fit` and `train`: absent, or a power in (0, 2].
fn check_yaw_scale(p: Option<f64>) -> Result<Option<YawScale>, ExitCode> {
    let Some(p) = p else { return Ok(None) };
    let s = YawScale::with_power(p);
    match s.check() {
        Ok(()) => Ok(Some(s)),
        Err(why) => Err(fail(format!("--yaw-scale {p}: {why}"))),
    }
}

/// `--epsilon-nm` of `fit` and `train`: absent, or three finite numbers > 0, and not with
/// `--epsilon-end`; returns the tubes.
fn check_epsilon_nm(
    e: Option<&[f64]>,
    end: Option<f64>,
) -> Result<Option<[f64; reach_shared::rbf::OUT]>, ExitCode> {
    let Some(v) = e else { return Ok(None) };
    if end.is_some() {
        return Err(fail("--epsilon-nm and --epsilon-end cannot be combined"));
    }
    match v.try_into() {
        Ok(t) if v.iter().all(|x| x.is_finite() && *x > 0.0) => Ok(Some(t)),
        _ => Err(fail(
            "--epsilon-nm must be three finite numbers > 0 (Nm per joint)",
        )),
    }
}

pub fn generate_main(a: GenerateArgs) -> ExitCode {
    if a.stride == 0 || a.samples == 0 {
        return fail("--samples and --stride must be at least 1");
    }
    if !(0.0..=1.0).contains(&a.fresh_start) {
        return fail("--fresh-start must be in [0, 1]");
    }
    let cfg = GenConfig {
        samples: a.samples,
        seed: a.seed,
        stride: a.stride,
        fresh_start: a.fresh_start,
        progress: !a.quiet,
        ..GenConfig::default()
    };
    let t = std::time::Instant::now();
    let d = data::generate(&cfg);
    let gen_s = t.elapsed().as_secs_f64();
    let t = std::time::Instant::now();
    if let Err(e) = d.save(&a.out) {
        return fail(format!("cannot write {}: {e}", a.out.display()));
    }
    eprintln!(
        "{} samples in {gen_s:.2} s, written to {} in {:.2} s",
        d.len(),
        a.out.display(),
        t.elapsed().as_secs_f64()
    );
    ExitCode::SUCCESS
}

fn fit_and_report(
    train: &Dataset,
    holdout: &Dataset,
    cfg: &FitConfig,
    meta: HashMap<String, String>,
) -> fit::Fitted {
    let f = fit::fit(train, cfg, meta);
    let mut net = f.model.network();
    let r = fit::rmse(&mut net, holdout);
    eprintln!(
        "fit: {} samples -> {} centers in {:.1} s (dual objectives {:.4?}); held-out RMSE {:.4?} Nm",
        train.len(),
        net.len(),
        f.seconds,
        f.dual_objectives,
        r
    );
    f
}

fn holdout_idx(n: usize, exclude: &[usize], k: usize, seed: u64) -> Vec<usize> {
    let mut taken = vec![false; n];
    for &i in exclude {
        taken[i] = true;
    }
    let cand: Vec<usize> = (0..n).filter(|i| !taken[*i]).collect();
    fit::pick(cand.len(), k, seed ^ 0x5eed)
        .into_iter()
        .map(|j| cand[j])
        .collect()
}

pub fn fit_main(a: FitArgs) -> ExitCode {
    let d = match Dataset::load(&a.data) {
        Ok(d) => d,
        Err(e) => return fail(e),
    };
    if !(a.gamma > 0.0 && a.c > 0.0 && a.epsilon >= 0.0) {
        return fail("--gamma and --c must be > 0, --epsilon >= 0");
    }
    if let Err(e) = check_epsilon_end(a.epsilon_end) {
        return e;
    }
    if let Err(e) = check_end_tube(a.end_tube, a.epsilon_end) {
        return e;
    }
    if let Err(e) = check_row_boxes(a.end_c, a.axis_c, a.epsilon_end, a.end_tube) {
        return e;
    }
    let epsilon_nm = match check_epsilon_nm(a.epsilon_nm.as_deref(), a.epsilon_end) {
        Ok(t) => t,
        Err(e) => return e,
    };
    let input_weights = match check_input_weights(a.input_weights.as_deref()) {
        Ok(w) => w,
        Err(e) => return e,
    };
    let yaw_scale = match check_yaw_scale(a.yaw_scale) {
        Ok(s) => s,
        Err(e) => return e,
    };
    let cfg = FitConfig {
        train_size: a.train_size,
        gamma: a.gamma,
        epsilon: a.epsilon,
        c: a.c,
        seed: a.seed,
        epsilon_end: a.epsilon_end,
        epsilon_nm,
        end_tube: a.end_tube,
        end_c: a.end_c,
        axis_c: a.axis_c,
        input_weights,
        input_frame: a.input_frame,
        yaw_scale,
        ..FitConfig::default()
    };
    let idx = fit::pick(d.len(), a.train_size, a.seed);
    let hold = d.select(&holdout_idx(d.len(), &idx, a.holdout, a.seed));
    let mut meta = HashMap::new();
    meta.insert("data".into(), a.data.display().to_string());
    let f = fit_and_report(&d.select(&idx), &hold, &cfg, meta);
    if let Err(e) = f.model.save(&a.out) {
        return fail(e);
    }
    eprintln!("model written to {}", a.out.display());
    ExitCode::SUCCESS
}

/// Runs a whole recipe; returns the model. `on_fit(k, model)` sees the model of every fit, k
/// DAgger rounds in (the last one is the model returned); its metadata records `dagger_rounds =
/// k`, as a recipe of k rounds would.
pub fn run_recipe(
    rc: &RecipeConfig,
    progress: bool,
    on_fit: &mut dyn FnMut(usize, &Model),
) -> Model {
    let mut generation = rc.generation;
    generation.progress = progress;
    let t = std::time::Instant::now();
    let d = data::generate(&generation);
    eprintln!(
        "generate: {} samples (stride {}) in {:.1} s",
        d.len(),
        generation.stride,
        t.elapsed().as_secs_f64()
    );
    let third = rc.fit.train_size / 3;
    let starts = rc.starts.min(third);
    // Start, axis-start and cross rows together take at most a third of a fit: a refit's base
    // part.
    let axis_starts = rc.axis_starts.min(third - starts);
    let crossing = rc.base_cross.min(third - starts - axis_starts);
    let pooled = starts + axis_starts + crossing;
    let idx = fit::pick(d.len(), rc.fit.train_size - pooled, rc.fit.seed);
    let hold = d.select(&holdout_idx(d.len(), &idx, 20_000, rc.fit.seed));
    let start_pool = if starts > 0 {
        let p = data::generate(&start_pool_config(starts, rc.fit.seed));
        eprintln!(
            "start pool: {} rows from about {} moves from rest (first {START_WINDOW_S} s)",
            p.len(),
            p.len() / 20
        );
        p
    } else {
        Dataset::default()
    };
    // `k` rows of a pool, drawn afresh for each fit by `seed` (none when `k` is 0).
    let draw = |pool: &Dataset, k: usize, seed: u64| {
        pool.select(&fit::pick(pool.len(), k.min(pool.len()), seed))
    };
    let start_rows = |seed: u64| draw(&start_pool, starts, seed);
    let cross_pool = if crossing > 0 {
        let t = std::time::Instant::now();
        let p = cross_pool(crossing, rc.fit.seed, rc.cross_rho);
        eprintln!(
            "cross pool: {} moving rows from the teacher's {} moves across the yaw axis in {:.1} s",
            p.len(),
            cross_pool_moves(crossing),
            t.elapsed().as_secs_f64()
        );
        p
    } else {
        Dataset::default()
    };
    let cross_rows = |seed: u64| draw(&cross_pool, crossing, seed);
    let axis_pool = if axis_starts > 0 {
        let p = axis_start_pool(axis_starts, rc.fit.seed);
        eprintln!(
            "axis-start pool: {} rows from the teacher's first {START_WINDOW_S} s of {} moves from rest near the yaw axis",
            p.len(),
            axis_start_pool_moves(axis_starts)
        );
        p
    } else {
        Dataset::default()
    };
    let axis_rows = |seed: u64| draw(&axis_pool, axis_starts, seed);
    let mut meta = HashMap::new();
    meta.insert("recipe_samples".into(), generation.samples.to_string());
    meta.insert("recipe_stride".into(), generation.stride.to_string());
    // `dagger_rounds` is set per fit (`with_rounds` below).
    meta.insert("dagger_moves".into(), rc.dagger_moves.to_string());
    if rc.dagger_long > 0 {
        meta.insert("dagger_long".into(), rc.dagger_long.to_string());
    }
    if rc.dagger_axis > 0 {
        meta.insert("dagger_axis".into(), rc.dagger_axis.to_string());
    }
    if rc.dagger_cross > 0 {
        meta.insert("dagger_cross".into(), rc.dagger_cross.to_string());
    }
    // Not at 0, so that the recipes without the near band keep their bytes.
    if rc.dagger_near > 0 {
        meta.insert("dagger_near".into(), rc.dagger_near.to_string());
    }
    if rc.dagger_payload > 0 {
        meta.insert("dagger_payload".into(), rc.dagger_payload.to_string());
    }
    if rc.dagger_max_speed != 10.0 {
        meta.insert("dagger_max_speed".into(), rc.dagger_max_speed.to_string());
    }
    // Recorded except at the rate of the models before R8e, whose files stay byte-stable.
    if rc.dagger_payload > 0 && rc.dagger_eta != validate::DAGGER_ETA_UNRECORDED {
        meta.insert("dagger_eta".into(), rc.dagger_eta.to_string());
    }
    if rc.dagger_payload > 0 && rc.dagger_release {
        meta.insert("dagger_release".into(), "true".into());
    }
    // Recorded whatever the round count, so that round K of a run holds the bytes of a K-round
    // recipe (round 0 included); not at 0, so that the uniform draw writes the bytes it did.
    if rc.dagger_spread != 0.0 {
        meta.insert("dagger_spread".into(), rc.dagger_spread.to_string());
    }
    if let Some(f) = rc.dagger_end_share {
        meta.insert("dagger_end_share".into(), f.to_string());
    }
    if crossing > 0 {
        meta.insert("recipe_base_cross".into(), crossing.to_string());
    }
    // Recorded off the cross set's distance only, so that the models before it keep their bytes.
    if (crossing > 0 || rc.dagger_cross > 0) && rc.cross_rho != validate::CROSS_RHO_M {
        meta.insert("recipe_cross_rho".into(), rc.cross_rho.to_string());
    }
    if axis_starts > 0 {
        meta.insert("recipe_axis_starts".into(), axis_starts.to_string());
    }
    if starts > 0 {
        meta.insert("recipe_starts".into(), starts.to_string());
        meta.insert("recipe_start_window_s".into(), START_WINDOW_S.to_string());
    }
    meta.insert("recipe_perturb".into(), generation.perturb.to_string());
    meta.insert(
        "recipe_fresh_start".into(),
        generation.fresh_start.to_string(),
    );
    let base = d.select(&idx);
    let mut fit_cfg = rc.fit.clone();
    if rc.output_scale == OutputScale::Base {
        let (m, s) = fit::zscore(&base.y, reach_shared::rbf::OUT);
        fit_cfg.output_norm = Some((m.try_into().unwrap(), s.try_into().unwrap()));
    }
    let mut first = base.clone();
    first.extend(&start_rows(rc.fit.seed + 900));
    first.extend(&cross_rows(rc.fit.seed + 910));
    first.extend(&axis_rows(rc.fit.seed + 920));
    if rc.keep_best > 0 {
        meta.insert("recipe_keep_best".into(), rc.keep_best.to_string());
    }
    if rc.keep_best_cross > 0 {
        meta.insert(
            "recipe_keep_best_cross".into(),
            rc.keep_best_cross.to_string(),
        );
    }
    let with_rounds = |k: usize| {
        let mut m = meta.clone();
        m.insert("dagger_rounds".into(), k.to_string());
        m
    };
    // `--keep-best`: every fit screened on the same selection moves; the best so far is kept.
    let selection = keep_best_moves(rc.keep_best, rc.keep_best_cross, rc.fit.seed);
    let mut best: Option<(Selection, usize, Model)> = None;
    let mut screen = |k: usize, m: &Model| {
        if selection.is_empty() {
            return;
        }
        let t = std::time::Instant::now();
        let (_, s) = validate::compare(&m.network(), &selection);
        let sel = Selection::of(&s);
        eprintln!(
            "keep-best: fit {k} on {} selection moves: {} lost, {} meet every goal ({:.1} s)",
            s.moves,
            s.lost,
            s.every_goal_met,
            t.elapsed().as_secs_f64()
        );
        if best.as_ref().is_none_or(|(b, _, _)| sel < *b) {
            best = Some((sel, k, m.clone()));
        }
    };
    let mut f = fit_and_report(&first, &hold, &fit_cfg, with_rounds(0));
    on_fit(0, &f.model);
    screen(0, &f.model);
    // DAgger: aggregate every round's visited states (labelled by the teacher); each refit draws
    // a third of the train set from the base data (start rows included) and two thirds from the
    // aggregate.
    let mut agg = Dataset::default();
    for round in 0..rc.dagger_rounds {
        let net = f.model.network();
        let extra = validate::dagger_round(
            &net,
            rc.fit.seed.wrapping_add(1000 + round as u64),
            &validate::DaggerRound {
                moves: rc.dagger_moves,
                long: rc.dagger_long,
                axis: rc.dagger_axis,
                cross: rc.dagger_cross,
                cross_rho: rc.cross_rho,
                near: rc.dagger_near,
                payload: rc.dagger_payload,
                stride: rc.dagger_stride,
                max_speed: rc.dagger_max_speed,
                eta: rc.dagger_eta,
                release: rc.dagger_release,
            },
        );
        agg.extend(&extra);
        let mut train = base.select(&fit::pick(
            base.len(),
            third - pooled,
            rc.fit.seed + round as u64,
        ));
        train.extend(&start_rows(rc.fit.seed + 901 + round as u64));
        train.extend(&cross_rows(rc.fit.seed + 911 + round as u64));
        train.extend(&axis_rows(rc.fit.seed + 921 + round as u64));
        let new = agg.select(&fit::pick_spread(
            &agg,
            rc.fit.train_size - third,
            rc.fit.seed + 77 + round as u64,
            rc.dagger_spread,
            rc.dagger_end_share,
        ));
        eprintln!(
            "dagger round {}: {} visited states labelled ({} aggregated), training on {} base ({} start rows, {} cross rows, {} axis-start rows) + {} visited",
            round + 1,
            extra.len(),
            agg.len(),
            train.len(),
            starts,
            crossing,
            axis_starts,
            new.len()
        );
        train.extend(&new);
        f = fit_and_report(&train, &hold, &fit_cfg, with_rounds(round + 1));
        on_fit(round + 1, &f.model);
        screen(round + 1, &f.model);
    }
    match best {
        Some((_, k, m)) => {
            eprintln!("keep-best: fit {k} kept (the fit after {k} DAgger rounds)");
            m
        }
        None => f.model,
    }
}

fn print_validation(rows: &[validate::Compared], s: &validate::Summary) {
    println!(
        "{:>3} {:>5} {:>8} | {:>9} {:>9} {:>7} {:>9} {:>8} | {:>8} {:>8}",
        "#",
        "C",
        "dist mm",
        "final mm",
        "rise s",
        "rise %",
        "overs mm",
        "path mm",
        "T rise",
        "T path"
    );
    for (i, r) in rows.iter().enumerate() {
        println!(
            "{:>3} {:>5.0} {:>8.1} | {:>9.3} {:>9.3} {:>+7.2} {:>9.3} {:>8.2} | {:>8.3} {:>8.2}",
            i,
            r.net.damping,
            r.net.distance * 1e3,
            r.net.final_error * 1e3,
            r.net.rise_s,
            r.rise_rel * 100.0,
            r.net.overshoot * 1e3,
            r.net.path_deviation * 1e3,
            r.teacher.rise_s,
            r.teacher.path_deviation * 1e3
        );
        if r.net.lost {
            println!("    ^ lost (protective stop, then recovered): counted as not reached");
        }
    }
    println!(
        "{} moves: {} lost, {} meet every goal; {} below 2.5 mm; final median {:.3} mm, worst {:.3} mm; worst |rise - teacher| {:.2} %; \
         worst overshoot {:.3} mm; worst path {:.2} mm (teacher {:.2} mm)",
        s.moves,
        s.lost,
        s.every_goal_met,
        s.reached_2_5mm,
        s.median_final_mm,
        s.worst_final_mm,
        s.worst_rise_rel * 100.0,
        s.worst_overshoot_mm,
        s.worst_path_mm,
        s.teacher_worst_path_mm
    );
}

pub fn train_main(a: TrainArgs) -> ExitCode {
    if let Err(e) = check_dagger(&a.over) {
        return e;
    }
    let mut rc = recipe(a.recipe, a.seed);
    a.over.apply(&mut rc);
    if let Err(e) = check_epsilon_end(rc.fit.epsilon_end) {
        return e;
    }
    if let Err(e) = check_end_tube(rc.fit.end_tube, rc.fit.epsilon_end) {
        return e;
    }
    let f = &rc.fit;
    if let Err(e) = check_row_boxes(f.end_c, f.axis_c, f.epsilon_end, f.end_tube) {
        return e;
    }
    match check_epsilon_nm(a.over.epsilon_nm.as_deref(), rc.fit.epsilon_end) {
        Ok(t) => rc.fit.epsilon_nm = t.or(rc.fit.epsilon_nm),
        Err(e) => return e,
    }
    match check_input_weights(a.over.input_weights.as_deref()) {
        Ok(w) => rc.fit.input_weights = w.or(rc.fit.input_weights),
        Err(e) => return e,
    }
    if let Some(f) = a.over.input_frame {
        rc.fit.input_frame = f;
    }
    match check_yaw_scale(a.over.yaw_scale) {
        Ok(y) => rc.fit.yaw_scale = y.or(rc.fit.yaw_scale),
        Err(e) => return e,
    }
    let recipe_name = format!("{:?}", a.recipe).to_lowercase();
    if let Some(dir) = &a.save_rounds
        && let Err(e) = std::fs::create_dir_all(dir)
    {
        return fail(format!(
            "cannot create --save-rounds {}: {e}",
            dir.display()
        ));
    }
    eprintln!("recipe: {rc:?}");
    let mut save_err = None;
    let mut on_fit = |k: usize, m: &Model| {
        let Some(dir) = &a.save_rounds else { return };
        let mut m = m.clone();
        m.metadata.insert("recipe".into(), recipe_name.clone());
        let p = dir.join(format!("round-{k}.safetensors"));
        match m.save(&p) {
            Ok(()) => eprintln!("round {k}: model written to {}", p.display()),
            Err(e) => {
                eprintln!("error: {e}");
                save_err.get_or_insert(e.to_string());
            }
        }
    };
    let mut model = run_recipe(&rc, !a.quiet, &mut on_fit);
    model.metadata.insert("recipe".into(), recipe_name);
    if let Err(e) = model.save(&a.out) {
        return fail(e);
    }
    eprintln!(
        "model written to {} ({} centers)",
        a.out.display(),
        model.params.weights.len() / 3
    );
    // A round file that could not be written fails the run, after the model itself is saved.
    if let Some(e) = save_err {
        return fail(format!("--save-rounds: {e}"));
    }
    if a.validate > 0 {
        let moves = validate::random_moves(2024, a.validate, 0.0, 15.0);
        let (rows, s) = validate::compare(&model.network(), &moves);
        print_validation(&rows, &s);
    }
    ExitCode::SUCCESS
}

pub fn validate_main(a: ValidateArgs) -> ExitCode {
    let m = match Model::load(&a.model) {
        Ok(m) => m,
        Err(e) => return fail(e),
    };
    if !(a.payload.is_finite() && (0.0..=10.0).contains(&a.payload)) {
        return fail("--payload must be in [0, 10] kg");
    }
    let moves = validate::validation_moves(a.set, a.seed, a.moves, a.payload, 15.0);
    let net = m.network().with_precision(a.precision.get());
    let (rows, s) = validate::compare(&net, &moves);
    if a.json {
        let v = serde_json::json!({ "summary": s, "moves": rows });
        println!("{}", serde_json::to_string_pretty(&v).expect("plain data"));
    } else {
        print_validation(&rows, &s);
    }
    ExitCode::SUCCESS
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `--dagger-eta` and `--dagger-max-speed` refuse what would silently train nonsense.
    #[test]
    fn dagger_overrides_are_checked() {
        let with = |eta: Option<f64>, speed: Option<f64>| {
            check_dagger(&Overrides {
                dagger_eta: eta,
                dagger_max_speed: speed,
                ..Overrides::default()
            })
            .is_ok()
        };
        assert!(with(None, None));
        assert!(with(Some(6e-5), Some(20.0)));
        assert!(with(Some(0.0), None), "0 freezes the loaded DAgger moves");
        for bad in [-1e-5, f64::NAN, f64::INFINITY] {
            assert!(!with(Some(bad), None), "--dagger-eta {bad}");
        }
        for bad in [0.0, -3.0, f64::NAN, f64::INFINITY] {
            assert!(!with(None, Some(bad)), "--dagger-max-speed {bad}");
        }
        // The two options from 0 to 1, each with a value inside the range.
        let spread = |a| Overrides {
            dagger_spread: Some(a),
            ..Overrides::default()
        };
        let end_share = |f| Overrides {
            dagger_end_share: Some(f),
            ..Overrides::default()
        };
        for (name, set, inside) in [
            ("--dagger-spread", spread as fn(f64) -> Overrides, 0.5),
            ("--dagger-end-share", end_share, 0.7),
        ] {
            let ok = |v: f64| check_dagger(&set(v)).is_ok();
            assert!(ok(0.0) && ok(inside) && ok(1.0), "{name}");
            for bad in [-0.1, 1.5, f64::NAN, f64::INFINITY] {
                assert!(!ok(bad), "{name} {bad}");
            }
        }
        // --cross-rho: a distance from the axis, not so small that the draw of moves stalls.
        let rho = |r| {
            check_dagger(&Overrides {
                cross_rho: Some(r),
                ..Overrides::default()
            })
            .is_ok()
        };
        assert!(rho(0.02) && rho(0.1) && rho(1.0));
        for bad in [0.0, 0.01, -0.1, 1.5, f64::NAN, f64::INFINITY] {
            assert!(!rho(bad), "--cross-rho {bad}");
        }
        // --dagger-near: its band lies beyond --cross-rho, so a --cross-rho at or past its
        // outer edge (0.25 m) would leave no move to draw (and the draw would never end).
        let near = |n: usize, r: Option<f64>| {
            check_dagger(&Overrides {
                dagger_near: Some(n),
                cross_rho: r,
                ..Overrides::default()
            })
            .is_ok()
        };
        assert!(near(200, None) && near(200, Some(0.2)) && near(0, Some(0.3)));
        assert!(!near(200, Some(0.25)) && !near(1, Some(0.5)));
    }

    /// The spread pick: distinct sorted rows, the same for a seed, a uniform pick at alpha 0,
    /// the rows near the end of a move at their uniform share, and the others taken from a
    /// sparse region far more often than a uniform pick takes them.
    #[test]
    fn the_spread_pick_favours_sparse_regions() {
        // Of 10 000 rows, 2000 at rest on the target (e = 0), 7000 crowded at one moving state
        // and 1000 on a lattice over five columns (values 0–3), each in a cell of its own (the
        // cells are 2 deviations, about 1.1 lattice steps, wide).
        let mut d = Dataset::default();
        for i in 0..10_000 {
            let mut x = [0.0; reach_shared::rbf::DIM];
            if i % 5 != 1 {
                x[6] = 0.3;
            }
            if i % 10 == 0 {
                let j = i / 10;
                for (c, v) in x.iter_mut().take(5).enumerate() {
                    *v = ((j >> (2 * c)) & 3) as f64;
                }
            }
            d.push(&x, &[0.0; reach_shared::rbf::OUT]);
        }
        let sparse = |v: &[usize]| v.iter().filter(|&&i| i % 10 == 0).count();
        let at_end = |v: &[usize]| v.iter().filter(|&&i| i % 5 == 1).count();
        let a = fit::pick_spread(&d, 500, 7, 1.0, None);
        assert_eq!(a, fit::pick_spread(&d, 500, 7, 1.0, None));
        assert_eq!(a.len(), 500);
        assert!(a.windows(2).all(|w| w[0] < w[1]), "distinct and sorted");
        assert_eq!(
            fit::pick_spread(&d, 500, 7, 0.0, None),
            fit::pick(d.len(), 500, 7)
        );
        assert_eq!(at_end(&a), 100, "the rows at rest keep their share");
        let uniform = sparse(&fit::pick(d.len(), 500, 7));
        assert!(
            (25..=80).contains(&uniform),
            "uniform: {uniform} of 500 sparse"
        );
        // At alpha 1 the crowded cell weighs as one row against the lattice's 999 cells.
        assert!(sparse(&a) > 350, "spread: {} of 400 sparse", sparse(&a));
        assert_eq!(fit::pick_spread(&d, 20_000, 7, 0.5, None).len(), d.len());
        // --dagger-end-share sets the rows at rest's share instead, at any alpha; a share
        // larger than the rows at rest can fill is made up from the others.
        for alpha in [0.0, 1.0] {
            let b = fit::pick_spread(&d, 500, 7, alpha, Some(0.6));
            assert_eq!((b.len(), at_end(&b)), (500, 300), "alpha {alpha}");
            assert!(b.windows(2).all(|w| w[0] < w[1]), "distinct and sorted");
        }
        let b = fit::pick_spread(&d, 9000, 7, 0.25, Some(0.0));
        assert_eq!((b.len(), at_end(&b)), (9000, 1000));
        let b = fit::pick_spread(&d, 3000, 7, 0.25, Some(1.0));
        assert_eq!((b.len(), at_end(&b)), (3000, 2000));
    }

    /// The shipped recipe fits tubes in Nm; a relative --epsilon or --epsilon-end replaces
    /// them (they cannot be combined), and other overrides keep them.
    #[test]
    fn relative_epsilon_overrides_replace_the_recipes_tubes_in_nm() {
        let tubes = Some([0.030, 0.063, 0.010]);
        let with = |o: Overrides| {
            let mut rc = recipe(Recipe::Default, 1);
            o.apply(&mut rc);
            rc.fit
        };
        assert_eq!(with(Overrides::default()).epsilon_nm, tubes);
        let f = with(Overrides {
            c: Some(300.0),
            ..Overrides::default()
        });
        assert_eq!((f.epsilon_nm, f.c), (tubes, 300.0));
        let f = with(Overrides {
            epsilon: Some(0.01),
            ..Overrides::default()
        });
        assert_eq!((f.epsilon_nm, f.epsilon), (None, 0.01));
        let f = with(Overrides {
            epsilon_end: Some(0.001),
            ..Overrides::default()
        });
        assert_eq!((f.epsilon_nm, f.epsilon_end), (None, Some(0.001)));
        assert_eq!(recipe(Recipe::Paper, 1).fit.epsilon_nm, None);
    }

    /// 2500 teacher rows (seeded) and those of them near the end of a move. Few samples end no
    /// move (each move of the generator has its share of them), hence the draw from 20 000.
    fn rows_and_end_rows(seed: u64) -> (Dataset, Vec<usize>) {
        let all = data::generate(&GenConfig {
            samples: 20_000,
            seed,
            stride: 25,
            ..GenConfig::default()
        });
        let d = all.select(&fit::pick(all.len(), 2500, seed));
        let end: Vec<usize> = (0..d.len())
            .filter(|&i| fit::near_end(&d.row(i).0))
            .collect();
        assert!(end.len() > 50, "{} rows near the end", end.len());
        (d, end)
    }

    /// The model of `cfg` on `d` and its train RMSE per joint on the rows `end`.
    fn fit_and_end_rmse(d: &Dataset, cfg: FitConfig, end: &[usize]) -> (Model, [f64; 3]) {
        let model = fit::fit(d, &cfg, HashMap::new()).model;
        let rmse = fit::rmse(&mut model.network(), &d.select(end));
        (model, rmse)
    }

    /// Every joint's RMSE near the end is lower with the option (`b`) than without (`a`).
    fn assert_tighter_near_the_end(a: [f64; 3], b: [f64; 3]) {
        assert_tighter("near the end", a, b);
    }

    /// Every joint's RMSE on the rows `what` is lower with the option (`b`) than without (`a`).
    fn assert_tighter(what: &str, a: [f64; 3], b: [f64; 3]) {
        for o in 0..3 {
            assert!(
                b[o] < a[o],
                "joint {o} {what}: RMSE {} vs {} Nm",
                b[o],
                a[o]
            );
        }
    }

    /// A per-row box (`key`, set by `with_c`) on `d` at C = 1: absent and equal to C it is
    /// one network (the metadata apart), at 100 the metadata says so; returns the RMSE per
    /// joint on `rows` without and with the raised box.
    fn row_c_fits(
        d: &Dataset,
        rows: &[usize],
        key: &str,
        with_c: fn(FitConfig, Option<f64>) -> FitConfig,
    ) -> ([f64; 3], [f64; 3]) {
        // A small C, so that the box binds.
        let cfg = FitConfig {
            train_size: d.len(),
            gamma: 0.05,
            c: 1.0,
            epsilon_nm: Some([0.01, 0.01, 0.005]),
            ..FitConfig::default()
        };
        let with = |c: Option<f64>| fit_and_end_rmse(d, with_c(cfg.clone(), c), rows);
        let ((plain, a), (same, _), (raised, b)) = (with(None), with(Some(1.0)), with(Some(100.0)));
        assert_eq!(plain.params, same.params);
        assert_eq!(raised.metadata.get(key).map(String::as_str), Some("100"));
        assert!(!plain.metadata.contains_key(key));
        (a, b)
    }

    /// `--end-tube K` narrows the tube of the rows near the end of a move only: K = 1 is the
    /// plain fit's network (the metadata apart), K < 1 fits those rows more tightly with the
    /// same tube, in Nm, elsewhere; and the option is checked.
    #[test]
    fn the_end_tube_narrows_the_fit_near_the_end_only() {
        let (d, end) = rows_and_end_rows(5);
        let cfg = FitConfig {
            train_size: d.len(),
            gamma: 0.05,
            epsilon_nm: Some([0.3, 0.3, 0.05]),
            ..FitConfig::default()
        };
        let with = |k: Option<f64>| {
            let c = FitConfig {
                end_tube: k,
                ..cfg.clone()
            };
            fit_and_end_rmse(&d, c, &end)
        };
        let ((plain, a), (one, _), (narrow, b)) = (with(None), with(Some(1.0)), with(Some(0.25)));
        assert_eq!(plain.params, one.params);
        assert_eq!(one.metadata.get("end_tube").map(String::as_str), Some("1"));
        assert!(!plain.metadata.contains_key("end_tube"));
        assert_eq!(narrow.params.output_scale, plain.params.output_scale);
        assert!(narrow.params.centers.len() > plain.params.centers.len());
        assert_tighter_near_the_end(a, b);
        let fail = |k: f64, e: Option<f64>| check_end_tube(Some(k), e).is_err();
        assert!(fail(0.0, None) && fail(-1.0, None) && fail(f64::NAN, None));
        assert!(fail(0.5, Some(0.002)) && !fail(0.5, None));
        assert!(check_end_tube(None, Some(0.002)).is_ok());
    }

    /// `--end-c C` raises the box of the rows near the end of a move only: C = the fit's C is
    /// the plain fit's network (the metadata apart), a larger C fits those rows more tightly
    /// where the box bound them; and the option is checked.
    #[test]
    fn the_end_c_loosens_the_box_near_the_end_only() {
        let (d, end) = rows_and_end_rows(6);
        let (a, b) = row_c_fits(&d, &end, "end_c", |f, c| FitConfig { end_c: c, ..f });
        assert_tighter_near_the_end(a, b);
        let fail =
            |c: f64, e: Option<f64>, t: Option<f64>| check_row_c("--end-c", Some(c), e, t).is_err();
        assert!(fail(0.0, None, None) && fail(f64::INFINITY, None, None));
        assert!(fail(300.0, Some(0.002), None) && fail(300.0, None, Some(0.5)));
        assert!(!fail(300.0, None, None) && check_row_c("--end-c", None, None, Some(0.5)).is_ok());
    }

    /// `--axis-c C` raises the box of the rows whose tip is near the yaw axis only: C = the
    /// fit's C is the plain fit's network (the metadata apart), a larger C fits those rows more
    /// tightly where the box bound them; and the option is checked under its own name.
    #[test]
    fn the_axis_c_loosens_the_box_near_the_yaw_axis_only() {
        let all = data::generate(&GenConfig {
            samples: 40_000,
            seed: 7,
            stride: 10,
            ..GenConfig::default()
        });
        let (near, far): (Vec<usize>, Vec<usize>) =
            (0..all.len()).partition(|&i| fit::near_axis(&all.row(i).0));
        assert!(near.len() > 50, "{} rows near the axis", near.len());
        let mut pick: Vec<usize> = far.iter().copied().step_by(far.len() / 2000).collect();
        pick.extend(&near);
        pick.sort_unstable();
        let d = all.select(&pick);
        let near_rows: Vec<usize> = (0..d.len())
            .filter(|&i| fit::near_axis(&d.row(i).0))
            .collect();
        let (a, b) = row_c_fits(&d, &near_rows, "axis_c", |f, c| FitConfig {
            axis_c: c,
            ..f
        });
        assert_tighter("near the axis", a, b);
        let check = |c: f64, e: Option<f64>, t: Option<f64>| {
            check_row_c("--axis-c", Some(c), e, t).is_err()
        };
        assert!(check(0.0, None, None) && check(f64::NAN, None, None));
        assert!(check(300.0, Some(0.002), None) && check(300.0, None, Some(0.5)));
        assert!(!check(300.0, None, None));
    }

    /// `--input-weights W` scales the z-scored inputs: weights of 1 are the plain fit's network
    /// (the metadata apart); the model's input scale is the deviation over the weight, so the
    /// network computes the scaled inputs itself; a weight of 2 on every column is the kernel
    /// of 4γ (the same fit up to the solver's rounding); and the option is checked.
    #[test]
    fn input_weights_scale_the_kernel_per_input() {
        let (d, _) = rows_and_end_rows(8);
        let cfg = FitConfig {
            train_size: d.len(),
            gamma: 0.05,
            epsilon_nm: Some([0.3, 0.3, 0.05]),
            ..FitConfig::default()
        };
        let with = |w: Option<[f64; 10]>, gamma: f64| {
            let c = FitConfig {
                input_weights: w,
                gamma,
                ..cfg.clone()
            };
            fit::fit(&d, &c, HashMap::new()).model
        };
        let plain = with(None, 0.05);
        let ones = with(Some([1.0; 10]), 0.05);
        assert_eq!(plain.params, ones.params);
        assert!(!plain.metadata.contains_key("input_weights"));
        assert_eq!(
            ones.metadata.get("input_weights").map(String::as_str),
            Some("1,1,1,1,1,1,1,1,1,1")
        );
        let mut w = [1.0; 10];
        w[1] = 2.0;
        w[9] = 0.5;
        let ard = with(Some(w), 0.05);
        for (k, wk) in w.iter().enumerate() {
            let want = plain.params.input_scale[k] / wk;
            assert!((ard.params.input_scale[k] - want).abs() <= 1e-15 * want);
        }
        assert_ne!(ard.params.weights, plain.params.weights);
        let (twice, wide) = (with(Some([2.0; 10]), 0.05), with(None, 0.2));
        let (mut a, mut b) = (twice.network(), wide.network());
        let mut worst: f64 = 0.0;
        for i in 0..d.len() {
            let x = d.row(i).0;
            let (p, q) = (a.predict(&x), b.predict(&x));
            for o in 0..3 {
                worst = worst.max((p[o] - q[o]).abs());
            }
        }
        assert!(worst < 0.01, "weights 2 vs 4γ: {worst} Nm apart");
        let fail = |v: &[f64]| check_input_weights(Some(v)).is_err();
        assert!(fail(&[1.0; 9]) && fail(&[1.0; 11]));
        let mut bad = [1.0; 10];
        for x in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            bad[3] = x;
            assert!(fail(&bad), "{x}");
        }
        assert_eq!(check_input_weights(Some(&w)).ok(), Some(Some(w)));
        assert!(check_input_weights(None).is_ok_and(|w| w.is_none()));
    }

    /// A fit of all `n` rows of a small test set in the arm frame, wide tubes.
    fn small_arm_fit(n: usize) -> FitConfig {
        FitConfig {
            train_size: n,
            gamma: 0.05,
            epsilon_nm: Some([0.3, 0.3, 0.05]),
            input_frame: InputFrame::Arm,
            ..FitConfig::default()
        }
    }

    /// `--yaw-scale`: the model says so (format version 3), the yaw output is fitted on τ1 / s(q)
    /// and multiplied back to fit the data, the pitch joints' fits do not change, and the CLI
    /// value is checked.
    #[test]
    fn a_yaw_scaled_fit_fits_the_yaw_torque_over_the_inertia_factor() {
        let (d, _) = rows_and_end_rows(8);
        let cfg = small_arm_fit(d.len());
        let s = YawScale::with_power(1.0);
        let plain = fit::fit(&d, &cfg, HashMap::new()).model;
        let scaled = fit::fit(
            &d,
            &FitConfig {
                yaw_scale: Some(s),
                ..cfg.clone()
            },
            HashMap::new(),
        )
        .model;
        assert_eq!(plain.params.yaw_scale, None);
        assert_eq!(scaled.params.yaw_scale, Some(s));
        let back = Model::from_bytes(&scaled.to_bytes()).expect("reads back");
        assert_eq!(back.params, scaled.params);
        assert_eq!(back.metadata.get("format_version").unwrap(), "3");
        // The yaw output was fitted on τ1 / s(q): its normalisation is that of those values.
        let n = d.len() as f64;
        let g: Vec<f64> = (0..d.len())
            .map(|i| {
                let (x, y) = d.row(i);
                y[0] / s.factor(x[1], x[2])
            })
            .collect();
        let mean = g.iter().sum::<f64>() / n;
        assert!((scaled.params.output_mean[0] - mean).abs() <= 1e-9 * mean.abs().max(1.0));
        assert_eq!(
            scaled.params.output_mean[1..],
            plain.params.output_mean[1..]
        );
        // The pitch joints are the same fit; the yaw torque, multiplied back, fits the data.
        let (mut a, mut b) = (plain.network(), scaled.network());
        let (mut se, mut var, mut pitch) = (0.0, 0.0, 0.0f64);
        let y0_mean = (0..d.len()).map(|i| d.row(i).1[0]).sum::<f64>() / n;
        for i in 0..d.len() {
            let (x, y) = d.row(i);
            let (p, q) = (a.predict(&x), b.predict(&x));
            se += (q[0] - y[0]).powi(2);
            var += (y[0] - y0_mean).powi(2);
            pitch = pitch.max((p[1] - q[1]).abs()).max((p[2] - q[2]).abs());
        }
        assert!(pitch < 1e-9, "the pitch torques differ by {pitch} Nm");
        assert!(
            se < 0.05 * var,
            "the yaw fit explains too little: {se} of {var}"
        );
        assert!(check_yaw_scale(Some(0.5)).is_ok_and(|y| y == Some(YawScale::with_power(0.5))));
        assert!(check_yaw_scale(None).is_ok_and(|y| y.is_none()));
        for bad in [0.0, -0.5, 2.5, f64::NAN] {
            assert!(check_yaw_scale(Some(bad)).is_err(), "{bad}");
        }
    }

    /// `--input-frame arm`: the model says so, its centers have no q1 (the column is dropped),
    /// it gives the same torque for a state turned about the yaw axis, and a fit on the same
    /// rows turned is the same network (to the solver's rounding); the world fit is not blind
    /// to the turn.
    #[test]
    fn an_arm_frame_fit_cannot_see_the_yaw() {
        let (d, _) = rows_and_end_rows(9);
        let cfg = small_arm_fit(d.len());
        let turn = |x: &[f64; 10], phi: f64| {
            let (s, c) = phi.sin_cos();
            let mut t = *x;
            t[0] += phi;
            t[6] = c * x[6] - s * x[7];
            t[7] = s * x[6] + c * x[7];
            t
        };
        let mut turned = Dataset::default();
        for i in 0..d.len() {
            let (x, y) = d.row(i);
            turned.push(&turn(&x, 0.3 + 0.001 * i as f64), &y);
        }
        let arm = fit::fit(&d, &cfg, HashMap::new()).model;
        let arm_t = fit::fit(&turned, &cfg, HashMap::new()).model;
        let world_cfg = FitConfig {
            input_frame: InputFrame::World,
            ..cfg.clone()
        };
        let world = fit::fit(&d, &world_cfg, HashMap::new()).model;
        assert_eq!(arm.params.frame, InputFrame::Arm);
        assert_eq!(world.params.frame, InputFrame::World);
        assert!(arm.params.centers.chunks_exact(10).all(|c| c[0] == 0.0));
        let (mut a, mut at, mut w) = (arm.network(), arm_t.network(), world.network());
        let (mut same, mut refit, mut world_moved) = (0.0f64, 0.0f64, 0.0f64);
        for i in (0..d.len()).step_by(7) {
            let x = d.row(i).0;
            let t = turn(&x, 0.8);
            let (p, q, r) = (a.predict(&x), a.predict(&t), at.predict(&x));
            let (u, v) = (w.predict(&x), w.predict(&t));
            for o in 0..3 {
                same = same.max((p[o] - q[o]).abs());
                refit = refit.max((p[o] - r[o]).abs());
                world_moved = world_moved.max((u[o] - v[o]).abs());
            }
        }
        assert!(same < 1e-9, "turned state: {same} Nm apart");
        assert!(refit < 1e-3, "fit on turned rows: {refit} Nm apart");
        assert!(world_moved > 0.1, "the world fit moved {world_moved} Nm");
    }

    /// Share of rows still far (‖e‖ > 0.1 m) from the target.
    fn far_share(d: &Dataset) -> f64 {
        let n = (0..d.len())
            .filter(|&i| data::speed_and_error(&d.row(i).0).1 > 0.1)
            .count();
        n as f64 / d.len() as f64
    }

    /// The start pool is made of move starts: most of its rows are still far from the target,
    /// against a minority in whole moves (which spend most of their time near the end).
    #[test]
    fn start_pool_rows_are_move_starts() {
        let pool = data::generate(&start_pool_config(10, 3));
        assert_eq!(pool.len(), 1000);
        let whole_moves = data::generate(&GenConfig {
            samples: 20_000,
            seed: 3,
            stride: 25,
            fresh_start: 1.0,
            ..GenConfig::default()
        });
        let (p, w) = (far_share(&pool), far_share(&whole_moves));
        // Measured: 0.985 and 0.32.
        assert!(p > 0.9, "start pool: {p:.3} of rows farther than 0.1 m");
        assert!(w < 0.5, "whole moves: {w:.3} of rows farther than 0.1 m");
    }

    /// 200k samples of the paper's procedure (seed 3, every 25th): the rows the pools are
    /// compared with.
    fn paper_rows() -> Dataset {
        data::generate(&GenConfig {
            samples: 200_000,
            seed: 3,
            stride: 25,
            ..GenConfig::default()
        })
    }

    /// Share of rows whose tip is within `rho` m of the yaw axis.
    fn axis_share(d: &Dataset, rho: f64) -> f64 {
        let n = (0..d.len())
            .filter(|&i| fit::axis_rho(&d.row(i).0) < rho)
            .count();
        n as f64 / d.len() as f64
    }

    /// The cross pool is the teacher's moving rows across the yaw axis: none near the end, many
    /// more near the axis than in the paper's procedure, and the same rows for a seed.
    #[test]
    fn the_cross_pool_holds_moving_rows_near_the_yaw_axis() {
        let pool = cross_pool(200, 3, validate::CROSS_RHO_M);
        assert!(pool.len() > 2000, "{} rows from 20 moves", pool.len());
        assert!((0..pool.len()).all(|i| !fit::near_end(&pool.row(i).0)));
        let base = paper_rows();
        let (p, b) = (axis_share(&pool, 0.15), axis_share(&base, 0.15));
        // Measured: 0.247 and 0.020.
        assert!(
            p > 5.0 * b,
            "within 0.15 m of the axis: pool {p:.3}, base {b:.3}"
        );
        assert_eq!(pool, cross_pool(200, 3, validate::CROSS_RHO_M));
        assert_ne!(pool, cross_pool(200, 4, validate::CROSS_RHO_M));
    }

    /// The axis-start pool is the teacher's first 0.2 s of moves from rest near the yaw axis:
    /// about 20 rows per move, far from the end of the move, their tips near the axis far more
    /// often than the paper's rows, and the same rows for a seed.
    #[test]
    fn the_axis_start_pool_holds_move_starts_near_the_yaw_axis() {
        let pool = axis_start_pool(200, 3);
        // 100 moves of 200 samples, every 10th labelled.
        assert_eq!(pool.len(), 100 * 20, "rows of 100 moves");
        assert!((0..pool.len()).all(|i| !fit::near_end(&pool.row(i).0)));
        let base = paper_rows();
        let (p, b) = (
            axis_share(&pool, validate::AXIS_START_POOL_RHO_M),
            axis_share(&base, validate::AXIS_START_POOL_RHO_M),
        );
        assert!(
            p > 0.8 && p > 3.0 * b,
            "within 0.35 m: pool {p:.3}, base {b:.3}"
        );
        assert_eq!(pool, axis_start_pool(200, 3));
        assert_ne!(pool, axis_start_pool(200, 4));
    }

    /// A given output normalisation is the model's, verbatim, and sets the ε-tube in Nm: the
    /// same fit with a 4× smaller scale keeps its (normalised) ε, so its tube in Nm is 4×
    /// narrower and it fits the same rows at least as tightly, with at least as many centers.
    #[test]
    fn fixed_output_normalisation_is_used_and_narrows_the_tube() {
        let d = data::generate(&GenConfig {
            samples: 1000,
            seed: 4,
            stride: 5,
            ..GenConfig::default()
        });
        let cfg = FitConfig {
            train_size: d.len(),
            gamma: 0.05,
            epsilon: 0.05,
            ..FitConfig::default()
        };
        let own = fit::fit(&d, &cfg, HashMap::new());
        let (m, s) = (own.model.params.output_mean, own.model.params.output_scale);
        let narrow = FitConfig {
            output_norm: Some((m, s.map(|v| v / 4.0))),
            ..cfg.clone()
        };
        let fixed = fit::fit(&d, &narrow, HashMap::new());
        assert_eq!(fixed.model.params.output_mean, m);
        assert_eq!(fixed.model.params.output_scale, s.map(|v| v / 4.0));
        assert_eq!(
            fixed
                .model
                .metadata
                .get("output_norm_from")
                .map(String::as_str),
            Some("base data")
        );
        assert!(!own.model.metadata.contains_key("output_norm_from"));
        let (a, b) = (
            fit::rmse(&mut own.model.network(), &d),
            fit::rmse(&mut fixed.model.network(), &d),
        );
        for o in 0..3 {
            assert!(b[o] < a[o], "joint {o}: train RMSE {} vs {} Nm", b[o], a[o]);
        }
        assert!(fixed.model.params.centers.len() >= own.model.params.centers.len());
    }
}
