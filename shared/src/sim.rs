//! The in-process closed loop: plant model and controller in one thread, no IPC.
//!
//! The same [`Runner`] and [`Controller`] as the daemons, called in the same order (observe,
//! compute, apply, adapt), so a daemon run without deadline misses logs the same bits.

use crate::control::Controller;
use crate::hold::{Brake, HoldEvent, SafeHold, StopCause, StopLimits};
use crate::log::LogRow;
use crate::msg::torque_flags;
use crate::runner::{MoveMetrics, MoveTracker, PlantOptions, Runner};
use crate::scenario::Scenario;

/// The result of a simulation.
#[derive(Debug, Clone)]
pub struct SimResult {
    pub moves: Vec<MoveMetrics>,
    pub samples: u64,
    pub sim_time_s: f64,
}

/// Runs `scenario` with `ctrl` to its end, handing each log row to `on_row`.
pub fn simulate<E>(
    scenario: &Scenario,
    ctrl: &mut Controller,
    opts: PlantOptions,
    mut on_row: impl FnMut(&LogRow) -> Result<(), E>,
) -> Result<SimResult, E> {
    let mut runner = Runner::new(scenario.clone(), opts);
    let mut tracker = MoveTracker::new();
    // The plant daemon's miss policy, speed and track monitors with its defaults (`reach-plant
    // --hold-after 2`, 20 rad/s, 0.5 m): a state the controller refuses is answered with SAFE_TORQUE,
    // which the plant does not apply.
    let mut hold = SafeHold::new(
        Brake::default(),
        2,
        StopLimits::default_at(scenario.rate_hz),
        runner.state(),
        runner.payload(),
    );
    let mut lost_moves: Vec<(u32, StopCause)> = Vec::new();
    while let Some(mut s) = runner.observe() {
        if let HoldEvent::StopEntered(cause) = hold.monitor(&s) {
            lost_moves.push((s.move_index, cause));
        }
        s.flags |= hold.state_flags();
        let out = ctrl.compute(&s);
        let answer = (out.flags & torque_flags::SAFE_TORQUE == 0).then_some(out.tau);
        if answer.is_some() {
            // As the plant: only a torque it accepts says whether the controller recovers.
            hold.answer_flags(out.flags);
        }
        let (tau, missed, _) = hold.torque(answer, runner.state(), runner.payload());
        let row = runner.apply(tau, missed);
        hold.applied(row.tau);
        ctrl.adapt(&s);
        tracker.push(&row);
        on_row(&row)?;
    }
    let mut moves = tracker.finish();
    crate::runner::mark_stops(&mut moves, &lost_moves);
    Ok(SimResult {
        moves,
        samples: runner.sample_index(),
        sim_time_s: runner.sample_index() as f64 * runner.dt(),
    })
}

/// The teacher with the true payload of each move (a baseline: the law on a perfect model).
pub fn simulate_teacher_knowing_payload<E>(
    scenario: &Scenario,
    opts: PlantOptions,
    mut on_row: impl FnMut(&LogRow) -> Result<(), E>,
) -> Result<SimResult, E> {
    let mut runner = Runner::new(scenario.clone(), opts);
    let mut tracker = MoveTracker::new();
    let mut ctrl = Controller::teacher();
    while let Some(s) = runner.observe() {
        ctrl.set_teacher_payload(runner.payload());
        let out = ctrl.compute(&s);
        let row = runner.apply(out.tau, false);
        tracker.push(&row);
        on_row(&row)?;
    }
    Ok(SimResult {
        moves: tracker.finish(),
        samples: runner.sample_index(),
        sim_time_s: runner.sample_index() as f64 * runner.dt(),
    })
}
