//! `reach-controller compare`: the controllers side by side on seeded random moves from rest with
//! 0, 1 and 2 kg payloads the controllers are not told about (the teacher with the true payload
//! is the reference).

use std::path::PathBuf;
use std::process::ExitCode;

use rayon::prelude::*;
use reach_shared::control::{AdaptConfig, Controller};
use reach_shared::model::Model;
use reach_shared::rbf::Precision;
use reach_shared::runner::{MoveMetrics, PlantOptions};
use reach_shared::scenario::Scenario;
use reach_shared::sim;
use reach_shared::slotine::SlotineLiGains;
use serde::Serialize;

use crate::AdaptArgs;
use crate::train::validate::{final_mm, median, random_moves, worst};

/// Flags of `compare`.
#[derive(Debug, clap::Args)]
pub struct CompareArgs {
    /// Model file for the frozen and the adaptive network.
    #[arg(long, default_value = "models/default.safetensors")]
    pub model: PathBuf,
    /// Number of random moves per payload.
    #[arg(long, default_value_t = 20)]
    pub moves: usize,
    /// Seed of the moves.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Payloads, kg.
    #[arg(long, value_delimiter = ',', default_value = "0,1,2")]
    pub payloads: Vec<f64>,
    /// Noise σ on the measured tip acceleration, m/s².
    #[arg(long, default_value_t = 0.0)]
    pub sensor_noise: f64,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Also print every move's final error (mm) and rise against the teacher's per controller.
    #[arg(long)]
    pub per_move: bool,
    /// Arithmetic of the networks' forward pass.
    #[arg(long, value_enum, default_value_t = crate::PrecisionArg::F64)]
    pub precision: crate::PrecisionArg,
    #[command(flatten)]
    pub adapt: AdaptArgs,
}

/// The controllers compared.
const NAMES: [&str; 5] = [
    "teacher, true payload",
    "teacher, nominal model",
    "frozen network",
    "adaptive network (EBP)",
    "Slotine-Li (1 parameter)",
];

#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub controller: &'static str,
    pub payload_kg: f64,
    pub moves: usize,
    pub final_median_mm: f64,
    pub final_worst_mm: f64,
    /// |rise / rise of the teacher with the true payload − 1|, median and worst.
    pub rise_rel_median: f64,
    pub rise_rel_worst: f64,
    pub path_median_mm: f64,
    pub path_worst_mm: f64,
    pub overshoot_worst_mm: f64,
    /// Moves the plant's protective stop had to catch.
    pub lost: usize,
    /// Moves that end below [`GOAL_FINAL_MM`] with a rise within [`GOAL_RISE_REL`] of the
    /// teacher's (issue 4's goal for the first loaded move).
    pub within_goal: usize,
}

/// The goal a move is counted against: final error below 1 mm …
pub const GOAL_FINAL_MM: f64 = 1.0;
/// … and rise time within 10 % of the teacher's with the true payload.
pub const GOAL_RISE_REL: f64 = 0.10;

/// Whether a move meets the goal; a lost move (final = inf) or one that never rose to 90 %
/// (rise NaN) does not.
fn within_goal(final_mm: f64, rise_rel: f64) -> bool {
    final_mm < GOAL_FINAL_MM && rise_rel.abs() <= GOAL_RISE_REL
}

fn run_one(
    sc: &Scenario,
    which: usize,
    model: &Model,
    precision: Precision,
    cfg: AdaptConfig,
    noise: f64,
) -> MoveMetrics {
    let net = || model.network().with_precision(precision);
    let opts = PlantOptions {
        acc_noise: noise,
        seed: 11,
        ..PlantOptions::default()
    };
    let mut sc = sc.clone();
    let ignore = |_: &reach_shared::log::LogRow| Ok::<(), ()>(());
    let r = match which {
        0 => sim::simulate_teacher_knowing_payload(&sc, opts, ignore),
        1 => sim::simulate(&sc, &mut Controller::teacher(), opts, ignore),
        2 => sim::simulate(&sc, &mut Controller::rbf(net(), cfg), opts, ignore),
        3 => {
            sc.adapt = true;
            sim::simulate(&sc, &mut Controller::rbf(net(), cfg), opts, ignore)
        }
        _ => sim::simulate(
            &sc,
            &mut Controller::slotine_li(SlotineLiGains::default(), sc.dt()),
            opts,
            ignore,
        ),
    };
    r.expect("no log").moves[0]
}

/// A move's rise time relative to the teacher's (with the true payload) on the same move, − 1.
fn rise_vs_teacher(m: &MoveMetrics, teacher: &MoveMetrics) -> f64 {
    m.rise_s / teacher.rise_s - 1.0
}

pub fn main(a: CompareArgs) -> ExitCode {
    let model = match Model::load(&a.model) {
        Ok(m) => m,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    if let Some(p) = a
        .payloads
        .iter()
        .find(|p| !(p.is_finite() && (0.0..=10.0).contains(*p)))
    {
        eprintln!("error: --payloads: {p} is outside [0, 10] kg");
        return ExitCode::from(2);
    }
    let cfg = match a.adapt.config() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let mut rows = Vec::new();
    for &p in &a.payloads {
        let moves = random_moves(a.seed, a.moves, p, 15.0);
        // results[controller][move]
        let results: Vec<Vec<MoveMetrics>> = (0..NAMES.len())
            .map(|w| {
                moves
                    .par_iter()
                    .map(|sc| run_one(sc, w, &model, a.precision.get(), cfg, a.sensor_noise))
                    .collect()
            })
            .collect();
        if a.per_move {
            for (i, sc) in moves.iter().enumerate() {
                let m = &sc.moves[0];
                print!(
                    "{p} kg move {i}: start {:?} target {:?} C {:.0}:",
                    sc.start, m.target, m.damping
                );
                for res in &results {
                    let rise = rise_vs_teacher(&res[i], &results[0][i]) * 100.0;
                    print!(" {:.3} ({rise:+.1} %)", final_mm(&res[i]));
                }
                println!();
            }
        }
        for (w, res) in results.iter().enumerate() {
            let rise_rel: Vec<f64> = res
                .iter()
                .zip(&results[0])
                .map(|(m, t)| rise_vs_teacher(m, t).abs())
                .collect();
            let finals: Vec<f64> = res.iter().map(final_mm).collect();
            let paths: Vec<f64> = res.iter().map(|m| m.path_deviation * 1e3).collect();
            let overs: Vec<f64> = res.iter().map(|m| m.overshoot * 1e3).collect();
            rows.push(Row {
                controller: NAMES[w],
                payload_kg: p,
                moves: res.len(),
                final_median_mm: median(finals.clone()),
                final_worst_mm: worst(finals.iter().copied()),
                rise_rel_median: median(rise_rel.clone()),
                rise_rel_worst: worst(rise_rel.iter().copied()),
                path_median_mm: median(paths.clone()),
                path_worst_mm: worst(paths.iter().copied()),
                overshoot_worst_mm: worst(overs.iter().copied()),
                lost: res.iter().filter(|m| m.lost).count(),
                within_goal: finals
                    .iter()
                    .zip(&rise_rel)
                    .filter(|(f, r)| within_goal(**f, **r))
                    .count(),
            });
        }
    }
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&rows).expect("plain data")
        );
        return ExitCode::SUCCESS;
    }
    // The goal's numbers in the header and the footnote come from the constants it is counted by.
    let (goal_mm, goal_pct) = (GOAL_FINAL_MM, GOAL_RISE_REL * 100.0);
    println!(
        "| payload | controller | final median / worst (mm) | rise vs teacher, median / worst | path median / worst (mm) | overshoot worst (mm) | lost | < {goal_mm} mm, rise within {goal_pct} % |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for r in &rows {
        println!(
            "| {} kg | {} | {:.3} / {:.3} | {:.1} % / {:.1} % | {:.2} / {:.2} | {:.3} | {} | {} of {} |",
            r.payload_kg,
            r.controller,
            r.final_median_mm,
            r.final_worst_mm,
            r.rise_rel_median * 100.0,
            r.rise_rel_worst * 100.0,
            r.path_median_mm,
            r.path_worst_mm,
            r.overshoot_worst_mm,
            r.lost,
            r.within_goal,
            r.moves
        );
    }
    println!(
        "{} seeded random moves from rest (seed {}), C in [450, 850], sensor noise {} m/s²; \
         lost: moves where the plant's protective stop caught the arm (final error counted as inf); \
         last column: moves below {goal_mm} mm with a rise within {goal_pct} % of the teacher's",
        a.moves, a.seed, a.sensor_noise
    );
    ExitCode::SUCCESS
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_goal_needs_both_the_end_and_the_rise() {
        assert!(within_goal(0.08, 0.0));
        assert!(within_goal(0.99, -0.10));
        assert!(!within_goal(1.0, 0.0), "1 mm is not below 1 mm");
        assert!(!within_goal(0.08, 0.101), "late");
        assert!(!within_goal(0.08, -0.2), "early");
        assert!(!within_goal(f64::INFINITY, 0.0), "lost");
        assert!(!within_goal(0.08, f64::NAN), "never rose to 90 %");
    }
}
