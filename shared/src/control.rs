//! The controller side of the loop, shared by the in-process simulation and the controller daemon.
//!
//! Per sample: [`Controller::compute`] turns state k into torque k (inference only, on the latency
//! path); after torque k is sent, [`Controller::adapt`] runs the EBP update with the measurement
//! that state k carries about torque k−1 (SPEC §6). Neither allocates, locks or does I/O; errors
//! are small `Copy` values.

use glam::DVec3;

use crate::arm::{Arm, Geometry};
use crate::hold::Brake;
use crate::msg::{InvalidState, StateSample, state_flags, torque_flags};
use crate::rbf::{DIM, EbpError, EbpRates, RbfNetwork};
use crate::slotine::{SlotineLi, SlotineLiGains};
use crate::teacher;

/// Which law computes the torque.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControllerKind {
    Teacher,
    Rbf,
    SlotineLi,
}

/// The network input x = [q, q̇, r − r_d, C] of a state sample, with each q wrapped into
/// [−π, π]: the training data never leave that range (the workspace keeps |q₁| < 1.5 rad), the
/// dynamics are 2π-periodic in q, and a joint that wound up after a loss of control must look
/// the same to the network as the arm it was trained on. Angles already in range pass unchanged
/// (the same bits), so wrapping changes nothing for a normal run.
#[inline]
pub fn network_input(s: &StateSample) -> [f64; DIM] {
    let e = core::array::from_fn(|i| s.tip[i] - s.target[i]);
    input_vector(&s.q, &s.qd, e, s.damping)
}

/// x = [wrap(q), q̇, e, C] from its parts (see [`network_input`]); the training data use it too.
#[inline]
pub fn input_vector(q: &[f64; 3], qd: &[f64; 3], e: [f64; 3], damping: f64) -> [f64; DIM] {
    use crate::math::wrap_angle;
    [
        wrap_angle(q[0]),
        wrap_angle(q[1]),
        wrap_angle(q[2]),
        qd[0],
        qd[1],
        qd[2],
        e[0],
        e[1],
        e[2],
        damping,
    ]
}

/// Settings of the on-line adaptation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdaptConfig {
    pub rates: EbpRates,
    /// Reset to the trained model when the normalised prediction error exceeds this (a guard
    /// against divergence), or on any non-finite parameter.
    pub reset_error: f64,
    /// Skip the EBP step for samples whose torque hit the ±80 Nm clip.
    pub skip_saturated: bool,
}

/// The service's cap on the EBP weight step's loop gain η·Σφ² (`EbpRates::max_gain`), chosen
/// by measurement on R8e (docs/adaptation.md, "Chatter at rest"): uncapped, η = 6e-5 makes the
/// gain 0.36–0.46 at rest on a target (Σφ² ≈ 6000–7600), where the loop through the measured
/// acceleration rang at 200 Hz on joint 1 in 10 of the 50 moves of `pick-and-place-10`; it
/// stopped at a cap of 0.3 and rang again at 0.4. 0.2 leaves a margin; mid-move, where Σφ² is
/// small, the cap does not bind. Per joint (session 16): only the yaw joint rang; capping joints
/// 2 and 3 at 0.2 too slowed learning a payload (seed-7 adaptive path median 4.94 / 10.73 mm at
/// 1 / 2 kg against 3.14 / 8.41 uncapped), and 0.3 there gives 3.48 / 8.81 mm with no chatter on
/// the soak plans, at 1.5× the torque jitter at rest under 0.05 m/s² sensor noise of 0.2 (0.069
/// against 0.045 Nm; uncapped 0.11).
pub const MAX_GAIN: [f64; 3] = [0.2, 0.3, 0.3];

impl Default for AdaptConfig {
    fn default() -> Self {
        // Chosen by measurement for the shipped model (docs/adaptation.md). The rate scales
        // with how many centers one sample touches (the step's loop gain is η·Σφ²), so a model
        // with narrower kernels or fewer centers wants more: 6e-5 for R8–R11 (Σφ² ≈ 6000–8000
        // at rest; 1.25e-4, right for the earlier model J, lost more arms with R8), 2e-3 for
        // the earlier γ = 0.05, N = 4248 model, and 3e-4 for R12, whose weighted inputs touch
        // about a fifth as much (Σφ² ≈ 1450 at rest): the loop gain of R11 at 6e-5. At R11's
        // 6e-5, R12 learned 2 kg too slowly (8 of 300 fresh moves more than 10 % late). R13
        // (30k picks) touches 1.26× R12's Σφ² and keeps 3e-4 (300 of 300 fresh moves ok at
        // 0, 1 and 2 kg), and so do R14 (the arm frame; about R13's Σφ², 300 of 300 again)
        // and R15 (1.21× R14's Σφ², 300 of 300).
        // Centers and γ stay fixed: moving them at even 1e-6 lost 5× more arms on 300 seeded
        // moves (docs/adaptation.md), and fixed they cost a third of the step.
        AdaptConfig {
            rates: EbpRates {
                weights: 3e-4,
                bias: 3e-4,
                centers: 0.0,
                gamma: 0.0,
                max_step: 0.05,
                max_error: 0.1,
                nlms_delta: None,
                max_gain: MAX_GAIN,
            },
            reset_error: 50.0,
            skip_saturated: true,
        }
    }
}

/// Torque for one sample and what happened on the way.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Output {
    pub tau: [f64; 3],
    /// [`torque_flags`].
    pub flags: u32,
}

/// What one call of [`Controller::adapt`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AdaptOutcome {
    /// Not adapting (teacher, adapt off, or no pair yet).
    Skipped,
    /// One EBP step; the normalised error norm before it.
    Stepped {
        error: f64,
    },
    /// The step was refused or the network was reset to the trained model.
    Refused(EbpError),
    Reset,
}

/// Counters kept by the controller.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Counters {
    pub samples: u64,
    pub rejected: u64,
    pub ebp_steps: u64,
    pub ebp_refused: u64,
    pub resets: u64,
    /// Protective stops of the plant seen (each resets an adaptive network and starts a
    /// recovery), and the samples answered by the recovery move.
    pub protective_stops: u64,
    pub recovery_samples: u64,
}

// Built once per controller and never moved on the per-sample path: the size gap is harmless.
#[allow(clippy::large_enum_variant)]
enum Law {
    Teacher {
        model: Arm,
    },
    SlotineLi(SlotineLi),
    Rbf {
        net: RbfNetwork,
        trained: RbfNetwork,
        cfg: AdaptConfig,
    },
}

/// A controller: the teacher or the RBF network, frozen or adaptive.
pub struct Controller {
    law: Law,
    /// (x, τ) of the previous sample, and of the one before (the EBP pair).
    last: Option<([f64; DIM], [f64; 3])>,
    pair: Option<([f64; DIM], [f64; 3])>,
    last_valid_q: Option<[f64; 3]>,
    counters: Counters,
    last_reset: bool,
    /// The last state was under the plant's protective stop.
    in_stop: bool,
    /// Recovering from a protective stop (see [`Controller::compute`]).
    recovering: bool,
    /// The recovery's integral action (see [`RECOVERY_KI`]).
    recovery_i: RecoveryIntegral,
}

/// The state of the recovery's integral action; `Default` at each protective stop.
#[derive(Debug, Clone, Copy, Default)]
struct RecoveryIntegral {
    /// ∫Δq dt per joint, rad·s.
    integral: [f64; 3],
    /// The plant time of the last recovery sample.
    last_t: Option<f64>,
    /// The recovery came to rest short of its goal: the integral is on.
    on: bool,
    /// The move whose goal the integral is for.
    move_index: Option<u32>,
}

/// The recovery's integral gain, s⁻¹: the brake's Δq becomes Δq + KI·∫Δq dt. The integral is
/// switched on only when the arm first comes to rest (every joint below 0.05 rad/s) outside the
/// hand-back tolerance and within [`RECOVERY_INTEGRATE_WITHIN`] of the goal: where the nominal
/// brake law stopped short because of a payload it cannot see. From then on it integrates every
/// sample. With Kp = 100 s⁻² and Kd = 20 s⁻¹ the loop s³ + Kd s² + Kp s + Kp·KI has its poles at
/// −13.8 and −3.1 ± 2.2j s⁻¹ (damping 0.81). A recovery that ends on its own never switches it
/// on, so it is exactly as before. (Integrating during the approach wound the integral up: an
/// unloaded arm overshot by 1 mm, its tip stopped for an instant at the turn, and the move
/// ended there by stillness 4–5 mm off. Integrating only at rest crept 2 kg in over 2.8 s.)
pub const RECOVERY_KI: f64 = 2.0;
/// rad; see [`RECOVERY_KI`].
pub const RECOVERY_INTEGRATE_WITHIN: f64 = 0.5;
/// Bound of KI·∫Δq per joint, rad (anti-windup). For scale: at rest the nominal brake carrying
/// 2 kg at the tip sags by 0.17–0.29 rad on the elbow in four stretched-out poses (computed from
/// its steady state; the test pose is the 0.29 one).
pub const RECOVERY_INTEGRAL_MAX: f64 = 1.0;

impl Controller {
    /// The teacher on the nominal arm (it does not know the payload).
    pub fn teacher() -> Self {
        Self::teacher_on(Arm::NOMINAL)
    }

    /// The teacher on a given model of the arm (e.g. one that knows the payload).
    pub fn teacher_on(model: Arm) -> Self {
        Self::with_law(Law::Teacher { model })
    }

    /// The classical baseline: a one-parameter Slotine–Li adaptive law for the tip payload
    /// (always adapting), at control period `dt`.
    pub fn slotine_li(gains: SlotineLiGains, dt: f64) -> Self {
        Self::with_law(Law::SlotineLi(SlotineLi::new(gains, dt)))
    }

    /// The payload estimate of the Slotine–Li law (None for the other laws).
    pub fn payload_estimate(&self) -> Option<f64> {
        match &self.law {
            Law::SlotineLi(l) => Some(l.m_hat),
            _ => None,
        }
    }

    /// The RBF network; adapts when the scenario asks for it.
    pub fn rbf(net: RbfNetwork, cfg: AdaptConfig) -> Self {
        let trained = net.clone();
        Self::with_law(Law::Rbf { net, trained, cfg })
    }

    fn with_law(law: Law) -> Self {
        Controller {
            law,
            last: None,
            pair: None,
            last_valid_q: None,
            counters: Counters::default(),
            last_reset: false,
            in_stop: false,
            recovering: false,
            recovery_i: RecoveryIntegral::default(),
        }
    }

    /// Tells a teacher the payload (for the baseline that knows it); no effect on the network.
    pub fn set_teacher_payload(&mut self, kg: f64) {
        if let Law::Teacher { model } = &mut self.law {
            model.payload = kg;
        }
    }

    pub fn kind(&self) -> ControllerKind {
        match self.law {
            Law::Teacher { .. } => ControllerKind::Teacher,
            Law::Rbf { .. } => ControllerKind::Rbf,
            Law::SlotineLi(_) => ControllerKind::SlotineLi,
        }
    }

    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// The network in use (None for the teacher).
    pub fn network(&self) -> Option<&RbfNetwork> {
        match &self.law {
            Law::Rbf { net, .. } => Some(net),
            Law::Teacher { .. } | Law::SlotineLi(_) => None,
        }
    }

    /// Forgets the sample history (a new plant attached); the network keeps what it learned.
    pub fn restart(&mut self) {
        self.last = None;
        self.pair = None;
        self.last_valid_q = None;
    }

    /// Back to the trained model.
    pub fn reset(&mut self) {
        if let Law::Rbf { net, trained, .. } = &mut self.law {
            net.copy_from(trained);
            self.counters.resets += 1;
            self.last_reset = true;
        }
    }

    /// The torque held when a state is refused: gravity compensation of the nominal arm at the
    /// last valid configuration (zero before any valid sample). The plant's own brake does the rest.
    pub fn safe_torque(&self) -> [f64; 3] {
        match self.last_valid_q {
            Some(q) => teacher::clip(Arm::NOMINAL.gravity(&Geometry::new(&q)).to_array()),
            None => [0.0; 3],
        }
    }

    /// Recovery after a protective stop. The arm was lost and may be anywhere: wound up, folded,
    /// on the elbow-up branch the law was never trained on. The recovery brings it back in joint
    /// space with the plant's computed-torque brake law on the nominal arm ([`Brake::toward`])
    /// towards the elbow-down solution of the current target, each joint to its nearest turn
    /// (a wound joint is not unwound), the joint error clamped to ±0.5 rad so that the speed
    /// stays near Kp·0.5/Kd = 2.5 rad/s, far below the plant's limit. `None` once the arm rests
    /// within 0.15 rad of it: the law takes over from there (what is left is a small tip error,
    /// the kind it handles).
    ///
    /// The brake law is the nominal arm's, so an unknown payload makes it sag: carrying 1.7 kg
    /// it came to rest 87 mm (more than 0.15 rad) off and never handed back (session 18). Hence
    /// the integral action ([`RECOVERY_KI`]) once it rests short of the goal, integrated over
    /// the plant's clock (`s.t`, so daemons and the in-process loop agree).
    fn recovery_torque(&mut self, s: &StateSample) -> Option<[f64; 3]> {
        let home = crate::arm::inverse_kinematics(DVec3::from_array(s.target)).ok()?;
        let dq: [f64; 3] = core::array::from_fn(|i| crate::math::wrap_angle(home[i] - s.q[i]));
        let still = s.qd.iter().all(|v| v.abs() < 0.05);
        if still && dq.iter().all(|d| d.abs() < 0.15) {
            return None;
        }
        // A new move (a new target, perhaps a new payload): what was integrated for the old goal
        // says nothing about the new one.
        let ri = &mut self.recovery_i;
        if ri.move_index != Some(s.move_index) {
            *ri = RecoveryIntegral {
                move_index: Some(s.move_index),
                last_t: ri.last_t,
                ..RecoveryIntegral::default()
            };
        }
        // A late or repeated sample adds nothing; a gap (misses) adds at most 50 ms.
        let dt = ri.last_t.map_or(0.0, |t| (s.t - t).clamp(0.0, 0.05));
        ri.last_t = Some(s.t);
        // Here the arm is moving, or at rest outside the tolerance (see RECOVERY_KI).
        let near = dq.iter().all(|d| d.abs() < RECOVERY_INTEGRATE_WITHIN);
        ri.on |= still && near;
        if ri.on && near {
            let bound = RECOVERY_INTEGRAL_MAX / RECOVERY_KI;
            for (i, d) in ri.integral.iter_mut().zip(dq) {
                *i = (*i + d * dt).clamp(-bound, bound);
            }
        }
        let dq: [f64; 3] =
            core::array::from_fn(|i| dq[i].clamp(-0.5, 0.5) + RECOVERY_KI * ri.integral[i]);
        let js = crate::arm::JointState { q: s.q, qd: s.qd };
        Some(Brake::default().toward(&Arm::NOMINAL, &dq, &js))
    }

    /// True while the controller answers with the recovery move after a protective stop.
    pub fn recovering(&self) -> bool {
        self.recovering
    }

    /// Torque k for state k (clipped to ±80 Nm).
    pub fn compute(&mut self, s: &StateSample) -> Output {
        self.counters.samples += 1;
        // The plant stopped the arm because it moved too fast: whatever the network adapted to
        // led there, so it starts again from the trained model.
        let stop = s.flags & state_flags::PROTECTIVE_STOP != 0;
        if stop && !self.in_stop {
            self.counters.protective_stops += 1;
            self.reset();
            self.recovering = true;
            self.recovery_i = RecoveryIntegral::default();
        }
        self.in_stop = stop;
        let mut flags = if self.last_reset {
            torque_flags::RESET
        } else {
            0
        };
        self.last_reset = false;
        if let Err(_why) = s.validate() {
            let _: InvalidState = _why;
            self.counters.rejected += 1;
            self.pair = None;
            self.last = None;
            return Output {
                tau: self.safe_torque(),
                flags: flags | torque_flags::SAFE_TORQUE,
            };
        }
        self.last_valid_q = Some(s.q);
        if self.recovering {
            if let Some(tau) = self.recovery_torque(s) {
                self.counters.recovery_samples += 1;
                // Not the law's torque: nothing to learn from it.
                self.pair = None;
                self.last = None;
                return Output {
                    tau,
                    flags: flags | torque_flags::RECOVERING,
                };
            }
            self.recovering = false;
        }
        let x = network_input(s);
        let tau = match &mut self.law {
            Law::Teacher { model } => {
                teacher::torque(model, &s.q, &s.qd, DVec3::from_array(s.target), s.damping)
            }
            Law::SlotineLi(l) => teacher::clip(l.torque(
                &s.q,
                &s.qd,
                DVec3::from_array(s.target),
                s.damping,
                s.move_index,
            )),
            Law::Rbf { net, trained, .. } => {
                if s.adapt() {
                    flags |= torque_flags::ADAPTING;
                }
                let t = teacher::clip(net.predict(&x));
                if t.iter().all(|v| v.is_finite()) {
                    t
                } else {
                    // Only an adapted network can get here: back to the trained one.
                    net.copy_from(trained);
                    self.counters.resets += 1;
                    flags |= torque_flags::SAFE_TORQUE | torque_flags::RESET;
                    self.safe_torque()
                }
            }
        };
        self.pair = self.last;
        self.last = Some((x, tau));
        Output { tau, flags }
    }

    /// The EBP update after torque k was sent, from the measurement in state k about torque k−1.
    pub fn adapt(&mut self, s: &StateSample) -> AdaptOutcome {
        let Law::Rbf { net, cfg, .. } = &mut self.law else {
            return AdaptOutcome::Skipped;
        };
        let not_ours =
            state_flags::PREV_MISSED | state_flags::SAFE_HOLD | state_flags::PROTECTIVE_STOP;
        if !s.adapt() || s.flags & not_ours != 0 {
            return AdaptOutcome::Skipped;
        }
        let Some((mut x, tau)) = self.pair.take() else {
            return AdaptOutcome::Skipped;
        };
        // A saturated torque says little about the law (the arm followed the clip, not the
        // network): learning from it corrupts the network on fast transients. Skip it.
        if cfg.skip_saturated && tau.iter().any(|t| t.abs() >= crate::arm::TAU_MAX) {
            return AdaptOutcome::Skipped;
        }
        let e_new = teacher::reassigned_error(
            x[9],
            DVec3::from_array(s.tip_vel_prev),
            DVec3::from_array(s.tip_acc),
        );
        x[6] = e_new.x;
        x[7] = e_new.y;
        x[8] = e_new.z;
        match net.ebp_step(&x, &tau, &cfg.rates) {
            Ok(e) => {
                self.counters.ebp_steps += 1;
                let err = crate::math::sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]);
                // A non-finite weight shows up in the next prediction (compute resets then); γ and
                // the error are checked here without a scan over all N parameters.
                if err.is_nan() || err > cfg.reset_error || !net.gamma.is_finite() {
                    self.reset();
                    return AdaptOutcome::Reset;
                }
                AdaptOutcome::Stepped { error: err }
            }
            Err(e) => {
                self.counters.ebp_refused += 1;
                AdaptOutcome::Refused(e)
            }
        }
    }
}
