//! The safe hold: when the controller has been silent for more than `--hold-after` periods the
//! plant brakes the arm in joint space around the position it had when the silence began:
//!
//!     τ = Kp (q_hold − q) − Kd q̇ + g(q)
//!
//! with g the gravity torque of the plant's own true model (payload included). The brake is
//! critically damped-ish for the arm's inertias (Kp = 200 Nm/rad, Kd = 30 Nm·s/rad by default:
//! ω ≈ 13 rad/s, ζ ≈ 1 on the shoulder) and is clipped to ±80 Nm like any torque.

use reach_shared::arm::{Arm, Geometry, JointState};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Brake {
    pub kp: f64,
    pub kd: f64,
}

impl Brake {
    /// The brake torque holding `q_hold`, for the arm carrying `payload` kg in state `s`.
    #[inline]
    pub fn torque(&self, q_hold: &[f64; 3], s: &JointState, payload: f64) -> [f64; 3] {
        let g = Arm::with_payload(payload).gravity(&Geometry::new(&s.q));
        let g = g.to_array();
        core::array::from_fn(|i| self.kp * (q_hold[i] - s.q[i]) - self.kd * s.qd[i] + g[i])
    }
}

/// Gravity compensation of the true model at `q`: the torque held before the first answer.
pub fn gravity(q: &[f64; 3], payload: f64) -> [f64; 3] {
    Arm::with_payload(payload)
        .gravity(&Geometry::new(q))
        .to_array()
}

#[cfg(test)]
mod tests {
    use super::*;
    use reach_shared::runner::{PlantOptions, Runner};
    use reach_shared::scenario::Scenario;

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
        let b = Brake {
            kp: 200.0,
            kd: 30.0,
        };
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
