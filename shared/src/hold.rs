//! What the plant applies when the controller does not answer in time, shared by the plant
//! daemon and the in-process simulation so that both react to a missing or refused torque the
//! same way (and a refused state gives the same trajectory in both).
//!
//! A miss holds the last applied torque. After more than `hold_after` misses in a row the plant
//! enters the safe hold: it brakes the arm in joint space around the position it had then, with
//! a computed-torque brake on its own true model (payload included),
//!
//! ```text
//! τ = H(q) (Kp (q_hold − q) − Kd q̇) + h0(q, q̇)
//! ```
//!
//! until a torque arrives in time again. Scaling by H gives every joint the same closed loop
//! (ω = 10 rad/s, ζ = 1 by default: Kp = 100 s⁻², Kd = 20 s⁻¹) whatever its inertia. A plain
//! joint PD cannot do that: the arm's rods have no axial inertia (SPEC §1), so with both links
//! along the yaw axis H₁₁ nearly vanishes, and a fixed Kd on that joint is a stiff term that RK4
//! at 1 kHz integrates into a limit cycle (seen: the arm "braked" at 7 rad/s for minutes). The
//! torque is clipped to ±80 Nm like any torque. A torque the controller flags `SAFE_TORQUE` (it refused the state) is
//! not an answer: applying it lets an arm the controller no longer understands spin up.
//!
//! The protective stop is the plant's speed monitor: when any joint turns faster than
//! `speed_limit` (20 rad/s by default; the teacher never passes 15 rad/s in the training data)
//! the controller has lost the arm. The plant then brakes with the same brake whatever the
//! controller says, until every joint has been slower than `rest_speed` for `rest_periods`
//! periods in a row, and hands the arm back. Without it a lost arm winds up and, folded onto
//! the yaw axis where that joint's inertia vanishes, spins until the integration overflows.
//!
//! The speed monitor alone misses an arm that is lost but slow: with no torque at all the arm
//! swings under gravity below the speed limit (up to 18.6 rad/s in `tests/lost_arm.rs`), and in
//! the hour soaks lost arms flailed for seconds below it (one for 7.8 s, its joints wound by
//! several turns). So the stop has a second
//! trigger, the track monitor: the tip is more than `track_limit` (0.5 m by default) from the
//! segment between where the move began and its target. Every move the law makes is meant to be
//! near that segment (the teacher's is straight); 0.5 m is above the steady sag of an arm that
//! carries 2 kg it was not told about (0.35 m at worst, `compare`) and below the swings of the
//! lost arms. While the controller answers with its recovery move (`RECOVERING`, a joint-space
//! move that may leave the line) the track monitor waits, and the segment starts again where
//! the law takes over.

use crate::arm::{Arm, Geometry, JointState};
use crate::msg::StateSample;
use glam::DVec3;

/// The computed-torque joint brake of the safe hold and the protective stop (gains per unit
/// inertia).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Brake {
    /// s⁻²
    pub kp: f64,
    /// s⁻¹
    pub kd: f64,
}

impl Default for Brake {
    fn default() -> Self {
        Brake {
            kp: 100.0,
            kd: 20.0,
        }
    }
}

impl Brake {
    /// The brake torque holding `q_hold`, for the arm carrying `payload` kg in state `s`.
    #[inline]
    pub fn torque(&self, q_hold: &[f64; 3], s: &JointState, payload: f64) -> [f64; 3] {
        let dq = core::array::from_fn(|i| q_hold[i] - s.q[i]);
        self.toward(&Arm::with_payload(payload), &dq, s)
    }

    /// τ = H (Kp Δq − Kd q̇) + h0 on `arm`, for the joint error Δq = q_goal − q, clipped to ±80 Nm.
    #[inline]
    pub fn toward(&self, arm: &Arm, dq: &[f64; 3], s: &JointState) -> [f64; 3] {
        let g = Geometry::new(&s.q);
        let acc = DVec3::new(
            self.kp * dq[0] - self.kd * s.qd[0],
            self.kp * dq[1] - self.kd * s.qd[1],
            self.kp * dq[2] - self.kd * s.qd[2],
        );
        let tau = arm.mass_matrix(&g) * acc + arm.h0(&g, &s.qd);
        crate::teacher::clip(tau.to_array())
    }
}

/// Gravity compensation of the true model at `q`: the torque held before the first answer.
pub fn gravity(q: &[f64; 3], payload: f64) -> [f64; 3] {
    Arm::with_payload(payload)
        .gravity(&Geometry::new(q))
        .to_array()
}

/// A change of the safe hold worth a log line (at most a few per second by the hysteresis).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HoldEvent {
    None,
    /// Entered after this many silent periods.
    Entered {
        silent: u64,
    },
    Released,
    /// The protective stop began (a joint passed the speed limit, or the tip left its track) or
    /// ended (the arm rests).
    StopEntered(StopCause),
    StopReleased,
}

/// What started a protective stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopCause {
    /// A joint turned faster than [`StopLimits::speed_limit`].
    Speed,
    /// The tip was farther than [`StopLimits::track_limit`] from its move's segment.
    Track,
}

/// Counters of the miss/hold policy.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct HoldCounts {
    pub misses: u64,
    pub max_consecutive_misses: u64,
    /// Periods applied with the brake (a subset of the misses).
    pub hold_periods: u64,
    /// Times the safe hold was entered.
    pub holds: u64,
    /// Times the protective stop was entered, and the periods it braked.
    pub protective_stops: u64,
    pub stop_periods: u64,
    /// Of `protective_stops`, those the track monitor started (the rest: the speed monitor).
    pub track_stops: u64,
}

/// The plant's speed and track monitors (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopLimits {
    /// rad/s on any joint that starts the protective stop.
    pub speed_limit: f64,
    /// m: the tip's distance from the segment between the move's start and its target that
    /// starts the protective stop; 0 (or infinity) turns the track monitor off.
    pub track_limit: f64,
    /// rad/s below which every joint must stay, for `rest_periods` periods, to end it.
    pub rest_speed: f64,
    pub rest_periods: u32,
}

impl StopLimits {
    /// The default track limit, m.
    pub const TRACK_LIMIT_M: f64 = 0.5;

    /// 20 rad/s and 0.5 m; released after 0.3 s below 0.05 rad/s at `rate_hz`.
    pub fn default_at(rate_hz: f64) -> Self {
        StopLimits {
            speed_limit: 20.0,
            track_limit: Self::TRACK_LIMIT_M,
            rest_speed: 0.05,
            rest_periods: ((0.3 * rate_hz) as u32).max(1),
        }
    }
}

/// The squared distance of `p` from the segment `a`–`b` (from `a` when they coincide).
#[inline]
pub fn segment_distance_sq(p: DVec3, a: DVec3, b: DVec3) -> f64 {
    let ab = b - a;
    let len_sq = ab.length_squared();
    let t = if len_sq > 0.0 {
        ((p - a).dot(ab) / len_sq).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (a + t * ab)).length_squared()
}

/// What a period applies: a torque as it is, or the brake towards a joint position.
#[derive(Debug, Clone, Copy)]
enum Pick {
    Torque([f64; 3]),
    Brake([f64; 3]),
}

/// The miss policy: hold the last torque, then brake. Allocation-free, O(1) per period.
#[derive(Debug, Clone)]
pub struct SafeHold {
    pub brake: Brake,
    pub hold_after: u32,
    pub limit: StopLimits,
    /// Protective stop: the position braked to, and the periods at rest so far.
    stop: Option<[f64; 3]>,
    resting: u32,
    /// Track monitor: the move being tracked and where its segment starts (None: anchor at the
    /// next state); and whether the controller's last answer was its recovery move.
    track: Option<(u32, DVec3)>,
    recovering: bool,
    last_tau: [f64; 3],
    silent: u64,
    q_hold: Option<[f64; 3]>,
    pub counts: HoldCounts,
}

impl SafeHold {
    /// Starts holding gravity compensation of `s` (the torque before any answer).
    pub fn new(
        brake: Brake,
        hold_after: u32,
        limit: StopLimits,
        s: &JointState,
        payload: f64,
    ) -> Self {
        SafeHold {
            brake,
            hold_after,
            limit,
            stop: None,
            resting: 0,
            track: None,
            recovering: false,
            last_tau: gravity(&s.q, payload),
            silent: 0,
            q_hold: None,
            counts: HoldCounts::default(),
        }
    }

    /// True while the brake is on (the plant marks its states `SAFE_HOLD`).
    pub fn holding(&self) -> bool {
        self.q_hold.is_some()
    }

    /// True while the protective stop brakes the arm (states are marked `PROTECTIVE_STOP`).
    pub fn stopped(&self) -> bool {
        self.stop.is_some()
    }

    /// Updates the protective stop for state `s` (the plant's own, before it is published);
    /// returns its change.
    pub fn monitor(&mut self, s: &StateSample) -> HoldEvent {
        let fastest = s.qd.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        match self.stop {
            None => {
                let cause = if fastest > self.limit.speed_limit {
                    Some(StopCause::Speed)
                } else if self.off_track(s) {
                    Some(StopCause::Track)
                } else {
                    None
                };
                let Some(cause) = cause else {
                    return HoldEvent::None;
                };
                self.stop = Some(s.q);
                self.resting = 0;
                self.track = None;
                self.counts.protective_stops += 1;
                if cause == StopCause::Track {
                    self.counts.track_stops += 1;
                }
                HoldEvent::StopEntered(cause)
            }
            Some(_) => {
                if fastest < self.limit.rest_speed {
                    self.resting += 1;
                } else {
                    self.resting = 0;
                }
                if self.resting >= self.limit.rest_periods {
                    self.stop = None;
                    HoldEvent::StopReleased
                } else {
                    HoldEvent::None
                }
            }
        }
    }

    /// The track monitor: true when the tip is farther than the track limit from the segment
    /// between the tracked move's start and its target. A new move (or the first state after a
    /// stop or a recovery) anchors the segment at the tip instead.
    fn off_track(&mut self, s: &StateSample) -> bool {
        let lim = self.limit.track_limit;
        if self.recovering || !(lim > 0.0 && lim.is_finite()) {
            self.track = None;
            return false;
        }
        let tip = DVec3::from_array(s.tip);
        match self.track {
            Some((index, start)) if index == s.move_index => {
                segment_distance_sq(tip, start, DVec3::from_array(s.target)) > lim * lim
            }
            _ => {
                self.track = Some((s.move_index, tip));
                false
            }
        }
    }

    /// Records the [`torque_flags`](crate::msg::torque_flags) of the controller's answer in
    /// time (a miss keeps the last): the track monitor waits while it says `RECOVERING`.
    pub fn answer_flags(&mut self, flags: u32) {
        self.recovering = flags & crate::msg::torque_flags::RECOVERING != 0;
    }

    /// The [`state_flags`](crate::msg::state_flags) the plant adds to the state it publishes:
    /// `SAFE_HOLD` while braking for a silent controller, `PROTECTIVE_STOP` during the stop.
    pub fn state_flags(&self) -> u32 {
        use crate::msg::state_flags::{PROTECTIVE_STOP, SAFE_HOLD};
        (if self.holding() { SAFE_HOLD } else { 0 })
            | (if self.stopped() { PROTECTIVE_STOP } else { 0 })
    }

    /// The torque for this period given the controller's answer (None: a miss or a refused
    /// state), whether it counts as missed, and any change of the hold. Under the protective
    /// stop the answer is ignored (not a miss: the controller did answer).
    pub fn torque(
        &mut self,
        answer: Option<[f64; 3]>,
        s: &JointState,
        payload: f64,
    ) -> ([f64; 3], bool, HoldEvent) {
        let (pick, missed, ev) = self.answer(answer, s);
        let pick = match self.stop {
            Some(qs) => {
                self.counts.stop_periods += 1;
                Pick::Brake(qs)
            }
            None => pick,
        };
        // The brake is computed once, for the position that wins.
        let tau = match pick {
            Pick::Torque(tau) => tau,
            Pick::Brake(q) => self.brake.torque(&q, s, payload),
        };
        (tau, missed, ev)
    }

    /// The miss bookkeeping for the controller's answer, and what it asks to apply.
    fn answer(&mut self, answer: Option<[f64; 3]>, s: &JointState) -> (Pick, bool, HoldEvent) {
        match answer {
            Some(tau) => {
                self.silent = 0;
                let ev = if self.q_hold.take().is_some() {
                    HoldEvent::Released
                } else {
                    HoldEvent::None
                };
                (Pick::Torque(tau), false, ev)
            }
            None => {
                self.counts.misses += 1;
                self.silent += 1;
                self.counts.max_consecutive_misses =
                    self.counts.max_consecutive_misses.max(self.silent);
                if self.silent > self.hold_after as u64 {
                    let mut ev = HoldEvent::None;
                    let qh = *self.q_hold.get_or_insert_with(|| {
                        self.counts.holds += 1;
                        ev = HoldEvent::Entered {
                            silent: self.silent,
                        };
                        s.q
                    });
                    self.counts.hold_periods += 1;
                    (Pick::Brake(qh), true, ev)
                } else {
                    (Pick::Torque(self.last_tau), true, HoldEvent::None)
                }
            }
        }
    }

    /// Records the torque actually applied (after the clip): what the next miss holds.
    pub fn applied(&mut self, tau: [f64; 3]) {
        self.last_tau = tau;
    }
}

#[cfg(all(test, feature = "std"))]
mod tests {
    use super::*;
    use crate::runner::{PlantOptions, Runner};
    use crate::scenario::Scenario;

    /// Braking from a moving state brings the arm to rest near where the brake started.
    #[test]
    fn brake_holds_the_arm() {
        let sc = Scenario::parse(
            "rate_hz = 1000\nstart = [0.3, -0.2, -0.3]\n[[move]]\ntarget = [0.45, 0.25, 0.1]\n\
             damping = 450\npayload_kg = 1.0\ntimeout_s = 10\n",
        )
        .unwrap();
        let mut r = Runner::new(sc, PlantOptions::default());
        // Let it fall freely for 50 ms, then brake.
        for _ in 0..50 {
            r.observe().unwrap();
            r.apply([0.0; 3], true);
        }
        let q_hold = r.state().q;
        let b = Brake::default();
        for _ in 0..3000 {
            // The move ends once the arm is still again: that is success too.
            if r.observe().is_none() {
                break;
            }
            let tau = b.torque(&q_hold, r.state(), r.payload());
            r.apply(tau, true);
        }
        let s = r.state();
        for i in 0..3 {
            assert!((s.q[i] - q_hold[i]).abs() < 0.05, "{s:?} vs {q_hold:?}");
            assert!(s.qd[i].abs() < 1e-3, "{s:?}");
        }
    }
}
