//! The plant side of the loop: the arm's physics, its sensors, and the scenario's move sequence.
//!
//! One [`Runner`] drives both the in-process simulation and the `reach-plant` daemon, so the two
//! run the same arithmetic in the same order. Each sample k:
//!
//! 1. [`Runner::observe`] reads the state at t_k, checks the end of the current move on it (a
//!    finished move hands over to the next at the same sample; after the last move the run ends
//!    and `None` is returned), and returns the [`StateSample`] for the controller;
//! 2. [`Runner::apply`] takes the torque for sample k, clips it, records the log row, samples the
//!    accelerometer and integrates one period (RK4, torque held).

use glam::DVec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::arm::{self, Arm, Geometry, JointState};
use crate::hold::StopCause;
use crate::log::LogRow;
use crate::msg::{PROTOCOL_VERSION, StateSample, state_flags};
use crate::scenario::Scenario;
use crate::teacher;

/// A move without a waypoint ends once the tip is slower than this, after having moved (m/s).
pub const STILL_SPEED: f64 = 1e-4;

/// Options of the simulated plant beyond the scenario.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantOptions {
    /// Standard deviation of Gaussian noise on the measured tip acceleration, m/s².
    pub acc_noise: f64,
    /// Standard deviation of Gaussian noise on the measured tip velocity, m/s.
    pub vel_noise: f64,
    /// Seed of the sensor noise.
    pub seed: u64,
    /// RK4 steps per control period.
    pub substeps: u32,
}

impl Default for PlantOptions {
    fn default() -> Self {
        PlantOptions {
            acc_noise: 0.0,
            vel_noise: 0.0,
            seed: 0,
            substeps: 1,
        }
    }
}

/// The simulated plant running a scenario.
pub struct Runner {
    scenario: Scenario,
    opts: PlantOptions,
    dt: f64,
    arm: Arm,
    state: JointState,
    k: u64,
    mv: usize,
    move_start_k: u64,
    moved: bool,
    done: bool,
    /// Accelerometer sample taken when the last torque was applied, and the velocity then.
    acc_meas: [f64; 3],
    vel_meas: [f64; 3],
    vel_meas_prev: [f64; 3],
    prev_missed: bool,
    rng: ChaCha8Rng,
    plant_id: u64,
}

/// What the runner reports about the sample just applied.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Applied {
    pub row: LogRow,
}

impl Runner {
    /// A runner at rest at the scenario's start (elbow-down IK). The scenario must be validated.
    pub fn new(scenario: Scenario, opts: PlantOptions) -> Self {
        let q = arm::inverse_kinematics(DVec3::from_array(scenario.start))
            .expect("a validated scenario starts inside the workspace");
        let dt = scenario.dt();
        let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
        let plant_id = rng.random::<u64>() | 1;
        Runner {
            dt,
            arm: Arm::with_payload(scenario.moves[0].payload_kg),
            scenario,
            opts,
            state: JointState { q, qd: [0.0; 3] },
            k: 0,
            mv: 0,
            move_start_k: 0,
            moved: false,
            done: false,
            acc_meas: [0.0; 3],
            vel_meas: [0.0; 3],
            vel_meas_prev: [0.0; 3],
            prev_missed: false,
            rng,
            plant_id,
        }
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    pub fn state(&self) -> &JointState {
        &self.state
    }

    pub fn sample_index(&self) -> u64 {
        self.k
    }

    pub fn move_index(&self) -> usize {
        self.mv
    }

    pub fn plant_id(&self) -> u64 {
        self.plant_id
    }

    pub fn is_done(&self) -> bool {
        self.done
    }

    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// The payload the physics carries now.
    pub fn payload(&self) -> f64 {
        self.arm.payload
    }

    fn noise(&mut self, sigma: f64) -> [f64; 3] {
        if sigma == 0.0 {
            return [0.0; 3];
        }
        let mut n = [0.0; 3];
        for v in &mut n {
            let z: f64 = StandardNormal.sample(&mut self.rng);
            *v = sigma * z;
        }
        n
    }

    /// Sample k: checks the end of the move in force and returns the state for the controller,
    /// or `None` once the last move has ended.
    pub fn observe(&mut self) -> Option<StateSample> {
        if self.done {
            return None;
        }
        let g = Geometry::new(&self.state.q);
        let tip = g.tip;
        let vel = g.j * DVec3::from_array(self.state.qd);
        let speed = vel.length();
        loop {
            let m = &self.scenario.moves[self.mv];
            let elapsed = (self.k - self.move_start_k) as f64 * self.dt;
            let dist = (tip - DVec3::from_array(m.target)).length();
            let ended = if m.switch_within_m > 0.0 {
                dist <= m.switch_within_m
            } else {
                self.moved && speed < STILL_SPEED
            } || elapsed >= m.timeout_s;
            if !ended {
                break;
            }
            self.mv += 1;
            if self.mv == self.scenario.moves.len() {
                self.mv -= 1;
                self.done = true;
                return None;
            }
            self.move_start_k = self.k;
            self.moved = false;
        }
        if speed >= STILL_SPEED {
            self.moved = true;
        }
        self.arm.payload = self.scenario.moves[self.mv].payload_kg;
        let vn = self.noise(self.opts.vel_noise);
        let m = &self.scenario.moves[self.mv];
        self.vel_meas_prev = self.vel_meas;
        self.vel_meas = [vel.x + vn[0], vel.y + vn[1], vel.z + vn[2]];
        let mut flags = 0;
        if self.scenario.adapt {
            flags |= state_flags::ADAPT;
        }
        if self.prev_missed {
            flags |= state_flags::PREV_MISSED;
        }
        Some(StateSample {
            seq: self.k,
            plant_id: self.plant_id,
            send_ns: 0,
            t: self.k as f64 / self.scenario.rate_hz,
            q: self.state.q,
            qd: self.state.qd,
            tip: tip.to_array(),
            tip_vel: self.vel_meas,
            tip_acc: self.acc_meas,
            tip_vel_prev: self.vel_meas_prev,
            target: m.target,
            damping: m.damping,
            move_index: self.mv as u32,
            flags,
            version: PROTOCOL_VERSION,
            _pad: 0,
        })
    }

    /// Applies the torque for sample k (clipped to ±80 Nm) and integrates to t_k+1. `missed`
    /// marks a torque the controller did not deliver in time (the caller passes the held one).
    pub fn apply(&mut self, tau: [f64; 3], missed: bool) -> LogRow {
        debug_assert!(!self.done, "apply after the run ended");
        let tau = teacher::clip(tau);
        let m = &self.scenario.moves[self.mv];
        let g = Geometry::new(&self.state.q);
        let vel = g.j * DVec3::from_array(self.state.qd);
        let row = LogRow {
            t: self.k as f64 / self.scenario.rate_hz,
            move_index: self.mv as u32,
            q: self.state.q,
            qd: self.state.qd,
            tau,
            tip: g.tip.to_array(),
            tip_vel: vel.to_array(),
            target: m.target,
            damping: m.damping,
            payload: self.arm.payload,
        };
        let acc = self.arm.tip_acceleration(&self.state, tau);
        let an = self.noise(self.opts.acc_noise);
        self.acc_meas = [acc.x + an[0], acc.y + an[1], acc.z + an[2]];
        let h = self.dt / self.opts.substeps as f64;
        for _ in 0..self.opts.substeps {
            self.state = self.arm.rk4_step(&self.state, tau, h);
        }
        self.prev_missed = missed;
        self.k += 1;
        row
    }
}

/// Per-move figures of merit.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct MoveMetrics {
    pub index: u32,
    pub start: [f64; 3],
    pub target: [f64; 3],
    pub damping: f64,
    pub payload: f64,
    /// Straight-line distance from start to target, m.
    pub distance: f64,
    /// |r − r_d| when the move ended, m.
    pub final_error: f64,
    /// Time from 10 % to 90 % of the distance, s (NaN if 90 % was never reached).
    pub rise_s: f64,
    /// Largest travel past the target along the start→target line, m.
    pub overshoot: f64,
    /// Largest distance of the tip from the straight start→target line, m.
    pub path_deviation: f64,
    /// Duration of the move, s.
    pub duration_s: f64,
    /// Largest |τ_i| applied, Nm.
    pub max_torque: f64,
    /// Largest |q̇_i|, rad/s: the margin to the plant's protective stop (20 rad/s by default).
    pub max_joint_speed: f64,
    /// Torque ripple at rest, Nm: the RMS over the rows where the tip is within
    /// [`REST_RADIUS_M`] of the target of max_i |τ_i(k+1) − 2τ_i(k) + τ_i(k−1)| (three such rows
    /// in a row); 0 when the move never rests there (a waypoint). A smooth settle at 1 kHz gives
    /// about 1e-7 Nm in-process (up to 6e-6 on the daemons); the EBP chatter of docs/adaptation.md
    /// gave 0.1–0.2 Nm.
    pub rest_ripple: f64,
    /// The controller lost the arm during this move: the plant's protective stop braked it (see
    /// `hold`), and the figures include the recovery. Set by [`mark_stops`] from the stops the
    /// loop saw (the in-process simulation and the plant daemon both do); the log has no column
    /// for it, so metrics from rows alone leave it false.
    pub lost: bool,
    /// Of a lost move: its first stop came from the track monitor (the tip strayed from the
    /// line), not from the speed monitor.
    pub off_track: bool,
}

impl MoveMetrics {
    /// The monitor whose protective stop first caught this move, if it was lost.
    pub fn stopped_by(&self) -> Option<StopCause> {
        match (self.lost, self.off_track) {
            (false, _) => None,
            (true, false) => Some(StopCause::Speed),
            (true, true) => Some(StopCause::Track),
        }
    }
}

/// Marks the moves that the protective stops `(move index, cause)` of a run caught as
/// [`MoveMetrics::lost`], and as [`MoveMetrics::off_track`] when a move's first stop came from the
/// track monitor. Indices past `moves` are ignored.
pub fn mark_stops(moves: &mut [MoveMetrics], stops: &[(u32, StopCause)]) {
    for &(i, cause) in stops {
        if let Some(m) = moves.get_mut(i as usize) {
            if !m.lost {
                m.off_track = cause == StopCause::Track;
            }
            m.lost = true;
        }
    }
}

/// The tip's distance to the target within which [`MoveMetrics::rest_ripple`] counts a row, m.
pub const REST_RADIUS_M: f64 = 1e-3;

/// Computes [`MoveMetrics`] row by row (no need to hold the log).
#[derive(Debug, Default)]
pub struct MoveTracker {
    cur: Option<Track>,
    done: Vec<MoveMetrics>,
}

#[derive(Debug)]
struct Track {
    m: MoveMetrics,
    t0: f64,
    t10: Option<f64>,
    t90: Option<f64>,
    last_t: f64,
    last_frac: f64,
    last_tip: [f64; 3],
    /// Torques of the last two rows while the tip rested within [`REST_RADIUS_M`] (newest
    /// last); cleared on a row outside it.
    rest_tau: [Option<[f64; 3]>; 2],
    ripple_sq: f64,
    ripple_n: u32,
}

impl MoveTracker {
    pub fn new() -> Self {
        Self::default()
    }

    fn close(&mut self, end_tip: [f64; 3], end_t: f64) {
        if let Some(tr) = self.cur.take() {
            let mut m = tr.m;
            m.final_error = (DVec3::from_array(end_tip) - DVec3::from_array(m.target)).length();
            m.duration_s = end_t - tr.t0;
            m.rise_s = match (tr.t10, tr.t90) {
                (Some(a), Some(b)) => b - a,
                _ => f64::NAN,
            };
            if tr.ripple_n > 0 {
                m.rest_ripple = (tr.ripple_sq / tr.ripple_n as f64).sqrt();
            }
            self.done.push(m);
        }
    }

    /// Feeds the next log row.
    pub fn push(&mut self, row: &LogRow) {
        let new_move = self
            .cur
            .as_ref()
            .is_none_or(|c| c.m.index != row.move_index);
        if new_move {
            self.close(row.tip, row.t);
            let start = DVec3::from_array(row.tip);
            let target = DVec3::from_array(row.target);
            self.cur = Some(Track {
                m: MoveMetrics {
                    index: row.move_index,
                    start: row.tip,
                    target: row.target,
                    damping: row.damping,
                    payload: row.payload,
                    distance: (target - start).length(),
                    final_error: f64::NAN,
                    rise_s: f64::NAN,
                    overshoot: 0.0,
                    path_deviation: 0.0,
                    duration_s: 0.0,
                    max_torque: 0.0,
                    max_joint_speed: 0.0,
                    rest_ripple: 0.0,
                    lost: false,
                    off_track: false,
                },
                t0: row.t,
                t10: None,
                t90: None,
                last_t: row.t,
                last_frac: 0.0,
                last_tip: row.tip,
                rest_tau: [None; 2],
                ripple_sq: 0.0,
                ripple_n: 0,
            });
        }
        let tr = self.cur.as_mut().expect("set above");
        let start = DVec3::from_array(tr.m.start);
        let target = DVec3::from_array(tr.m.target);
        let tip = DVec3::from_array(row.tip);
        let d0 = tr.m.distance;
        let to_target = (tip - target).length();
        if d0 > 1e-9 {
            let u = (target - start) / d0;
            let s = (tip - start).dot(u);
            tr.m.overshoot = tr.m.overshoot.max(s - d0);
            let perp = ((tip - start) - s * u).length();
            tr.m.path_deviation = tr.m.path_deviation.max(perp);
            let frac = 1.0 - to_target / d0;
            // First crossings, interpolated linearly between samples.
            let cross = |lvl: f64, a: f64, b: f64, ta: f64, tb: f64| -> f64 {
                if b == a {
                    tb
                } else {
                    ta + (lvl - a) / (b - a) * (tb - ta)
                }
            };
            if tr.t10.is_none() && frac >= 0.1 {
                tr.t10 = Some(cross(0.1, tr.last_frac, frac, tr.last_t, row.t));
            }
            if tr.t90.is_none() && frac >= 0.9 {
                tr.t90 = Some(cross(0.9, tr.last_frac, frac, tr.last_t, row.t));
            }
            tr.last_frac = frac;
        }
        for t in row.tau {
            tr.m.max_torque = tr.m.max_torque.max(t.abs());
        }
        for w in row.qd {
            tr.m.max_joint_speed = tr.m.max_joint_speed.max(w.abs());
        }
        if to_target < REST_RADIUS_M {
            if let [Some(a), Some(b)] = tr.rest_tau {
                let mut d = 0.0f64;
                for i in 0..3 {
                    d = d.max((row.tau[i] - 2.0 * b[i] + a[i]).abs());
                }
                tr.ripple_sq += d * d;
                tr.ripple_n += 1;
            }
            tr.rest_tau = [tr.rest_tau[1], Some(row.tau)];
        } else {
            tr.rest_tau = [None; 2];
        }
        tr.last_t = row.t;
        tr.last_tip = row.tip;
    }

    /// Closes the last move at the last row seen and returns all moves.
    pub fn finish(mut self) -> Vec<MoveMetrics> {
        if let Some(tr) = &self.cur {
            let (tip, t) = (tr.last_tip, tr.last_t);
            self.close(tip, t);
        }
        self.done
    }

    /// Moves closed so far.
    pub fn completed(&self) -> &[MoveMetrics] {
        &self.done
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(k: u32, mv: u32, x: f64, tau: [f64; 3], qd: [f64; 3]) -> LogRow {
        LogRow {
            t: k as f64 * 1e-3,
            move_index: mv,
            q: [0.0; 3],
            qd,
            tau,
            tip: [x, 0.0, 0.0],
            tip_vel: [0.0; 3],
            target: [0.1, 0.0, 0.0],
            damping: 600.0,
            payload: 0.0,
        }
    }

    /// Move 0 comes in smoothly and holds a constant torque at rest; move 1 (same target) rests
    /// with joint 2 alternating ±a, the chatter's shape; move 2 never comes within 1 mm.
    #[test]
    fn tracker_reports_joint_speed_and_the_torque_ripple_at_rest_only() {
        let mut tr = MoveTracker::new();
        let mut k = 0;
        for i in 0..100 {
            let x = 0.1 * (1.0 - (-(i as f64) / 10.0).exp());
            let w = if i == 20 { -3.5 } else { 1.0 };
            tr.push(&row(
                k,
                0,
                x,
                [1.0, 2.0 + 1e-3 * i as f64, 3.0],
                [0.0, w, 0.0],
            ));
            k += 1;
        }
        let a = 0.05;
        for i in 0..50 {
            let s = if i % 2 == 0 { a } else { -a };
            tr.push(&row(k, 1, 0.1, [1.0, 2.0 + s, 3.0], [0.0; 3]));
            k += 1;
        }
        for i in 0..50 {
            let s = if i % 2 == 0 { a } else { -a };
            tr.push(&row(k, 2, 0.05, [1.0 + s, 2.0, 3.0], [0.0; 3]));
            k += 1;
        }
        let m = tr.finish();
        assert_eq!(m.len(), 3);
        assert_eq!(m[0].max_joint_speed, 3.5);
        // Torque linear in k while resting: its second difference is 0 (to rounding).
        assert!(m[0].rest_ripple < 1e-12, "{}", m[0].rest_ripple);
        // ±a alternating: |τ(k+1) − 2τ(k) + τ(k−1)| = 4a on every row.
        assert!(
            (m[1].rest_ripple - 4.0 * a).abs() < 1e-12,
            "{}",
            m[1].rest_ripple
        );
        assert_eq!(m[2].rest_ripple, 0.0);
    }
}
