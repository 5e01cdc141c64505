//! The model-based law of SPEC §2 (eq. 7): the tip behaves like a point mass m on a spring K and a
//! damper C tied to the target,
//!
//! ```text
//! τ = H (m J)⁻¹ ( −K (r − r_d) − C J q̇ − m A ) + h0,
//! ```
//!
//! clipped to ±80 Nm per joint.

use glam::DVec3;

use crate::arm::{Arm, Geometry, TAU_MAX};

/// Virtual point mass, kg.
pub const MASS: f64 = 26.0;
/// Spring stiffness, N/m.
pub const STIFFNESS: f64 = 1000.0;
/// The allowed damping range, Ns/m.
pub const DAMPING_MIN: f64 = 450.0;
pub const DAMPING_MAX: f64 = 850.0;

/// Clips each joint torque to ±80 Nm.
#[inline]
pub fn clip(tau: [f64; 3]) -> [f64; 3] {
    tau.map(|t| t.clamp(-TAU_MAX, TAU_MAX))
}

/// The teacher on arm model `model` (the nominal arm, or one that knows the payload), unclipped.
pub fn torque_unclipped(
    model: &Arm,
    q: &[f64; 3],
    qd: &[f64; 3],
    target: DVec3,
    damping: f64,
) -> [f64; 3] {
    let g = Geometry::new(q);
    let qdv = DVec3::from_array(*qd);
    let e = g.tip - target;
    let rd = g.j * qdv;
    let a = Arm::drift(&g, qd);
    let force = -STIFFNESS * e - damping * rd - MASS * a;
    // q̈ = (m J)⁻¹ F; J is regular away from the singular set (full stretch, the z axis).
    let qdd = g.j.inverse() * (force / MASS);
    model.inverse_dynamics(&g, qd, &qdd.to_array()).to_array()
}

/// The teacher law, clipped to ±80 Nm.
pub fn torque(model: &Arm, q: &[f64; 3], qd: &[f64; 3], target: DVec3, damping: f64) -> [f64; 3] {
    clip(torque_unclipped(model, q, qd, target, damping))
}

/// The tip displacement that makes a measured motion satisfy eq. 1 (input reassignment, eq. 15):
/// (r − r_d)_new = −(C ṙ_m + m r̈_m) / K.
#[inline]
pub fn reassigned_error(damping: f64, tip_vel: DVec3, tip_acc: DVec3) -> DVec3 {
    -(damping * tip_vel + MASS * tip_acc) / STIFFNESS
}
