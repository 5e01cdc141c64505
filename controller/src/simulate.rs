//! `reach-controller simulate`: the in-process, deterministic closed loop.

use std::process::ExitCode;

use reach_shared::control::{AdaptConfig, Controller};
use reach_shared::hold::StopCause;
use reach_shared::model::Model;
use reach_shared::rbf::Precision;
use reach_shared::runner::{MoveMetrics, PlantOptions};
use reach_shared::scenario::Scenario;
use reach_shared::sim;

use crate::{ControllerArg, SimulateArgs};

/// Builds the controller a command asks for; a bad model is a message and exit code 2.
pub fn build_controller_with(
    kind: ControllerArg,
    model: Option<&std::path::Path>,
    adapt: AdaptConfig,
    precision: Precision,
) -> Result<Controller, (String, u8)> {
    match kind {
        ControllerArg::Teacher => Ok(Controller::teacher()),
        ControllerArg::SlotineLi => Ok(Controller::slotine_li(
            reach_shared::slotine::SlotineLiGains::default(),
            1e-3,
        )),
        ControllerArg::Rbf => {
            let path = model.ok_or(("--controller rbf needs --model FILE".to_string(), 2))?;
            let m = Model::load(path).map_err(|e| (format!("{e}"), 2))?;
            Ok(Controller::rbf(
                m.network().with_precision(precision),
                adapt,
            ))
        }
    }
}

/// Prints the per-move table.
pub fn print_table(moves: &[MoveMetrics]) {
    println!(
        "{:>4} {:>6} {:>7} {:>12} {:>9} {:>11} {:>10} {:>8} {:>8} {:>10} {:>10}",
        "move",
        "C",
        "load kg",
        "distance mm",
        "rise s",
        "overshoot mm",
        "path mm",
        "final mm",
        "time s",
        "peak rad/s",
        "ripple Nm"
    );
    for m in moves {
        println!(
            "{:>4} {:>6.0} {:>7.2} {:>12.1} {:>9.3} {:>11.3} {:>10.3} {:>8.3} {:>8.3} {:>10.2} {:>10.1e}",
            m.index,
            m.damping,
            m.payload,
            m.distance * 1e3,
            m.rise_s,
            m.overshoot * 1e3,
            m.path_deviation * 1e3,
            m.final_error * 1e3,
            m.duration_s,
            m.max_joint_speed,
            m.rest_ripple
        );
        if let Some(cause) = m.stopped_by() {
            println!(
                "     ^ lost: the plant's protective stop ({}) braked the arm and the controller \
                 recovered it; the figures include the recovery",
                match cause {
                    StopCause::Track => "the tip left its line",
                    StopCause::Speed => "a joint too fast",
                }
            );
        }
    }
}

pub fn main(a: SimulateArgs) -> ExitCode {
    let scenario = match Scenario::load(&a.scenario) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    if !a.sensor_noise.is_finite() || a.sensor_noise < 0.0 {
        eprintln!(
            "error: --sensor-noise {} must be a finite number >= 0",
            a.sensor_noise
        );
        return ExitCode::from(2);
    }
    let adapt = match a.adapt.config() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let mut ctrl = if a.teacher_knows_payload {
        if a.controller != ControllerArg::Teacher {
            eprintln!("error: --teacher-knows-payload needs --controller teacher");
            return ExitCode::from(2);
        }
        None
    } else {
        match build_controller_with(a.controller, a.model.as_deref(), adapt, a.precision.get()) {
            Ok(c) => Some(c),
            Err((msg, code)) => {
                eprintln!("error: {msg}");
                return ExitCode::from(code);
            }
        }
    };
    let opts = PlantOptions {
        acc_noise: a.sensor_noise,
        seed: a.seed,
        ..PlantOptions::default()
    };
    let mut writer = match &a.log {
        Some(p) => match reach_shared::log::create(p) {
            Ok(w) => Some(w),
            Err(e) => {
                eprintln!("error: cannot create log {}: {e}", p.display());
                return ExitCode::from(2);
            }
        },
        None => None,
    };
    let started = std::time::Instant::now();
    let result = match ctrl.as_mut() {
        Some(c) => sim::simulate(&scenario, c, opts, |row| match writer.as_mut() {
            Some(w) => w.write(row),
            None => Ok(()),
        }),
        None => {
            sim::simulate_teacher_knowing_payload(&scenario, opts, |row| match writer.as_mut() {
                Some(w) => w.write(row),
                None => Ok(()),
            })
        }
    };
    let wall = started.elapsed().as_secs_f64();
    if let Some(w) = writer.as_mut()
        && let Err(e) = w.flush()
    {
        eprintln!("error: writing the log: {e}");
        return ExitCode::from(2);
    }
    let r = match result {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: writing the log: {e}");
            return ExitCode::from(2);
        }
    };
    if a.json {
        let v = serde_json::json!({
            "scenario": a.scenario.display().to_string(),
            "controller": format!("{:?}", a.controller).to_lowercase(),
            "samples": r.samples,
            "sim_time_s": r.sim_time_s,
            "wall_s": wall,
            "moves": r.moves,
        });
        println!("{}", serde_json::to_string_pretty(&v).expect("plain data"));
    } else {
        print_table(&r.moves);
        println!(
            "{} samples, {:.3} s simulated in {:.3} s ({:.0}x real time)",
            r.samples,
            r.sim_time_s,
            wall,
            r.sim_time_s / wall.max(1e-9)
        );
    }
    ExitCode::SUCCESS
}
