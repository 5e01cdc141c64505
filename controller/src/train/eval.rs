//! `eval`: a model's torque error against labelled data, broken down by the kind of state.
//!
//! The held-out RMSE that `fit` prints is an average over the teacher's distribution, where
//! most rows are near the end of a move. Closed-loop behaviour depends on the rare states too
//! (a move's start: at rest with a large error) and on the static fit at the target (the final
//! error), so this reports the error per class of state (docs/learning.md).

use std::path::PathBuf;
use std::process::ExitCode;

use rayon::prelude::*;
use reach_shared::model::Model;
use reach_shared::rbf::{DIM, OUT};

use super::data::{Dataset, speed_and_error};

/// `eval`: torque error of a model by kind of state.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// Model file (safetensors, SPEC §7).
    #[arg(long)]
    pub model: PathBuf,
    /// Labelled data from `generate` (`.csv` or `.bin`), e.g. `generate --samples 200000
    /// --seed 99 --stride 25 --fresh-start 1`.
    #[arg(long)]
    pub data: PathBuf,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// A class of states, by joint speed ‖q̇‖ (rad/s) and tip error ‖e‖ (m).
#[derive(Debug, Clone, Copy)]
pub struct StateClass {
    pub name: &'static str,
    pub qd: (f64, f64),
    pub e: (f64, f64),
}

const INF: f64 = f64::INFINITY;

/// The classes reported (docs/learning.md, "Move starts"); bounds are half-open `[lo, hi)`.
pub const CLASSES: [StateClass; 7] = [
    StateClass::new("all", (0.0, INF), (0.0, INF)),
    StateClass::new(
        "rest start: |qd| < 0.3, |e| > 0.2 m",
        (0.0, 0.3),
        (0.2, INF),
    ),
    StateClass::new(
        "near a start: |qd| < 1, |e| > 0.2 m",
        (0.0, 1.0),
        (0.2, INF),
    ),
    StateClass::new("moving: |qd| > 1 rad/s", (1.0, INF), (0.0, INF)),
    StateClass::new("mid-move: 1 cm < |e| < 0.2 m", (0.0, INF), (0.01, 0.2)),
    StateClass::new("near the end: |e| < 1 cm", (0.0, INF), (0.0, 0.01)),
    StateClass::new(
        "at rest on target: |e| < 2 mm, |qd| < 0.02",
        (0.0, 0.02),
        (0.0, 0.002),
    ),
];

impl StateClass {
    const fn new(name: &'static str, qd: (f64, f64), e: (f64, f64)) -> StateClass {
        StateClass { name, qd, e }
    }

    #[cfg(test)]
    fn contains(&self, x: &[f64; DIM]) -> bool {
        let (qd, e) = speed_and_error(x);
        self.holds(qd, e)
    }

    /// Whether a state with joint speed `qd` and tip error `e` is in the class.
    fn holds(&self, qd: f64, e: f64) -> bool {
        qd >= self.qd.0 && qd < self.qd.1 && e >= self.e.0 && e < self.e.1
    }
}

/// Error statistics of one class, per joint (Nm).
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct ClassError {
    pub name: &'static str,
    pub rows: usize,
    pub rmse: [f64; OUT],
    pub max_abs: [f64; OUT],
}

/// Per class: sum of squared errors and largest |error| per joint, and the row count.
type Acc = ([f64; OUT], [f64; OUT], usize);

/// The model's prediction error (prediction − label) on every row, per class.
pub fn by_class(model: &Model, data: &Dataset) -> Vec<ClassError> {
    const CHUNK: usize = 4096;
    // Per chunk of rows: (sum of squares, max |err|, rows) per class, merged in chunk order so
    // the figures do not depend on the thread count.
    let parts: Vec<Vec<Acc>> = data
        .x
        .par_chunks(CHUNK * DIM)
        .zip(data.y.par_chunks(CHUNK * OUT))
        .map(|(xs, ys)| {
            let mut net = model.network();
            let mut acc: Vec<Acc> = vec![([0.0; OUT], [0.0; OUT], 0); CLASSES.len()];
            for (x, y) in xs.chunks_exact(DIM).zip(ys.chunks_exact(OUT)) {
                let x: &[f64; DIM] = x.try_into().expect("rows of DIM");
                let p = net.predict(x);
                let (qd, e) = speed_and_error(x);
                for (c, a) in CLASSES.iter().zip(acc.iter_mut()) {
                    if c.holds(qd, e) {
                        for o in 0..OUT {
                            let d = p[o] - y[o];
                            a.0[o] += d * d;
                            a.1[o] = a.1[o].max(d.abs());
                        }
                        a.2 += 1;
                    }
                }
            }
            acc
        })
        .collect();
    CLASSES
        .iter()
        .enumerate()
        .map(|(k, c)| {
            let (mut se, mut mx, mut n) = ([0.0; OUT], [0.0f64; OUT], 0usize);
            for p in &parts {
                for o in 0..OUT {
                    se[o] += p[k].0[o];
                    mx[o] = mx[o].max(p[k].1[o]);
                }
                n += p[k].2;
            }
            ClassError {
                name: c.name,
                rows: n,
                rmse: se.map(|s| {
                    if n > 0 {
                        (s / n as f64).sqrt()
                    } else {
                        f64::NAN
                    }
                }),
                max_abs: if n > 0 { mx } else { [f64::NAN; OUT] },
            }
        })
        .collect()
}

/// The ε-tube of the fit in Nm per joint (ε × output scale), when the model records its ε
/// (one per joint when it was fitted with `--epsilon-nm`).
pub fn tube_nm(model: &Model) -> Option<[f64; OUT]> {
    if let Some(v) = model.metadata.get("epsilon_nm") {
        let e: Vec<f64> = v
            .split(',')
            .map(str::parse)
            .collect::<Result<_, _>>()
            .ok()?;
        return e.try_into().ok();
    }
    let eps: f64 = model.metadata.get("epsilon")?.parse().ok()?;
    Some(model.params.output_scale.map(|s| eps * s))
}

pub fn main(a: EvalArgs) -> ExitCode {
    let model = match Model::load(&a.model) {
        Ok(m) => m,
        Err(e) => return super::fail(e),
    };
    let data = match Dataset::load(&a.data) {
        Ok(d) => d,
        Err(e) => return super::fail(e),
    };
    if data.is_empty() {
        return super::fail(format!("{}: no rows", a.data.display()));
    }
    let classes = by_class(&model, &data);
    let tube = tube_nm(&model);
    if a.json {
        let v = serde_json::json!({
            "model": a.model.display().to_string(),
            "centers": model.params.weights.len() / OUT,
            "tube_nm": tube,
            "classes": classes,
        });
        println!("{}", serde_json::to_string_pretty(&v).expect("plain data"));
        return ExitCode::SUCCESS;
    }
    println!(
        "{} ({} centers) on {} rows of {}; torque error per joint, Nm",
        a.model.display(),
        model.params.weights.len() / OUT,
        data.len(),
        a.data.display()
    );
    println!(
        "{:<44} {:>7} | {:>20} | {:>20}",
        "states", "rows", "RMSE j1 / j2 / j3", "max |err|"
    );
    for c in &classes {
        println!(
            "{:<44} {:>7} | {:>6.3} {:>6.3} {:>6.3} | {:>6.2} {:>6.2} {:>6.2}",
            c.name,
            c.rows,
            c.rmse[0],
            c.rmse[1],
            c.rmse[2],
            c.max_abs[0],
            c.max_abs[1],
            c.max_abs[2]
        );
    }
    if let Some(t) = tube {
        println!(
            "ε-tube of the fit: {:.3} / {:.3} / {:.3} Nm",
            t[0], t[1], t[2]
        );
    }
    ExitCode::SUCCESS
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn classes_split_states_as_documented() {
        let mut x = [0.0; DIM];
        // At rest, 0.5 m from the target: a rest start, near a start, not moving.
        x[6] = 0.5;
        let names: Vec<_> = CLASSES
            .iter()
            .filter(|c| c.contains(&x))
            .map(|c| c.name)
            .collect();
        assert_eq!(names.len(), 3, "{names:?}");
        assert!(names[1].starts_with("rest start"));
        // On the target and still.
        x[6] = 0.001;
        let names: Vec<_> = CLASSES
            .iter()
            .filter(|c| c.contains(&x))
            .map(|c| c.name)
            .collect();
        assert_eq!(names, ["all", CLASSES[5].name, CLASSES[6].name]);
        // Moving fast mid-move.
        x[3] = 2.0;
        x[6] = 0.05;
        assert!(CLASSES[3].contains(&x) && CLASSES[4].contains(&x));
        assert!(!CLASSES[1].contains(&x) && !CLASSES[6].contains(&x));
    }
}
