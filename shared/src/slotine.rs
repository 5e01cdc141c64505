//! A classical baseline: the Slotine–Li adaptive law with one parameter, the tip payload m̂.
//!
//! A point mass at the tip enters the dynamics linearly, τ = τ_arm + m̂ Y, so a one-parameter
//! Slotine–Li law is exact for this change. The desired motion is the teacher's: a reference
//! model (the virtual point mass of eq. 1) is integrated from the state at the start of each move,
//! and the arm tracks it:
//!
//! ```text
//! r̃ = r − r_m,  ṙ_r = ṙ_m − Λ r̃,  r̈_r = r̈_m − Λ (ṙ − ṙ_m)
//! q̇_r = J⁻¹ ṙ_r,  q̈_r = J⁻¹ (r̈_r − J̇ q̇_r),  s = q̇ − q̇_r
//! τ = H(m̂) q̈_r + C(q, q̇; m̂) q̇_r + g(q; m̂) − K_D s
//! dm̂/dt = −Γ Yᵀ s,   Y = Jᵀ (J q̈_r + J̇ q̇_r + g ẑ)
//! ```
//!
//! C(q, q̇) q̇_r with the Christoffel C is the symmetric bilinear form of the velocity terms:
//! ½ (Q(q̇ + q̇_r) − Q(q̇) − Q(q̇_r)) with Q(v) = h0(q, v) − g(q), three Newton–Euler passes.

use glam::DVec3;

use crate::arm::{Arm, G, Geometry};
use crate::teacher::{MASS, STIFFNESS};

/// Gains of the law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlotineLiGains {
    /// Λ, 1/s.
    pub lambda: f64,
    /// K_D, Nm·s/rad.
    pub kd: f64,
    /// Γ, kg per (N·m·s of Yᵀ s).
    pub gamma: f64,
    /// Bounds of the estimate, kg.
    pub m_max: f64,
}

impl Default for SlotineLiGains {
    fn default() -> Self {
        SlotineLiGains {
            lambda: 20.0,
            kd: 20.0,
            gamma: 2.0,
            m_max: 5.0,
        }
    }
}

/// The law's state: the payload estimate and the reference model of the move in force.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlotineLi {
    pub gains: SlotineLiGains,
    pub m_hat: f64,
    dt: f64,
    /// Reference model position and velocity; `None` until the first sample of a move.
    reference: Option<(DVec3, DVec3)>,
    target: DVec3,
    move_index: u32,
}

impl SlotineLi {
    pub fn new(gains: SlotineLiGains, dt: f64) -> Self {
        SlotineLi {
            gains,
            m_hat: 0.0,
            dt,
            reference: None,
            target: DVec3::ZERO,
            move_index: u32::MAX,
        }
    }

    /// Bilinear velocity term C(q, a) b for arm `arm`.
    fn coriolis(arm: &Arm, g: &Geometry, a: DVec3, b: DVec3) -> DVec3 {
        let grav = arm.gravity(g);
        let q = |v: DVec3| arm.h0(g, &v.to_array()) - grav;
        0.5 * (q(a + b) - q(a) - q(b))
    }

    /// J̇(q̇) v by a central difference of J along q̇.
    fn jdot(q: &[f64; 3], qd: DVec3, v: DVec3) -> DVec3 {
        let h = 1e-6;
        let qv = DVec3::from_array(*q);
        let jp = Geometry::new(&(qv + h * qd).to_array()).j;
        let jm = Geometry::new(&(qv - h * qd).to_array()).j;
        (jp - jm) * v / (2.0 * h)
    }

    /// Torque for one sample (unclipped), advancing the reference model and the estimate by dt.
    pub fn torque(
        &mut self,
        q: &[f64; 3],
        qd: &[f64; 3],
        target: DVec3,
        damping: f64,
        move_index: u32,
    ) -> [f64; 3] {
        let g = Geometry::new(q);
        let qdv = DVec3::from_array(*qd);
        let r = g.tip;
        let v = g.j * qdv;
        if self.reference.is_none() || move_index != self.move_index || target != self.target {
            self.reference = Some((r, v));
            self.move_index = move_index;
            self.target = target;
        }
        let (rm, vm) = self.reference.expect("set above");
        let am = (-STIFFNESS * (rm - target) - damping * vm) / MASS;
        let lam = self.gains.lambda;
        let vr = vm - lam * (r - rm);
        let ar = am - lam * (v - vm);
        let jinv = g.j.inverse();
        let qdr = jinv * vr;
        let jdot_qdr = Self::jdot(q, qdv, qdr);
        let qddr = jinv * (ar - jdot_qdr);
        let s = qdv - qdr;
        let arm = Arm::with_payload(self.m_hat);
        let h = arm.mass_matrix(&g);
        let tau =
            h * qddr + Self::coriolis(&arm, &g, qdv, qdr) + arm.gravity(&g) - self.gains.kd * s;
        // Adaptation and the reference model, one period ahead (explicit Euler on m̂, exact enough
        // at 1 kHz; RK2 on the linear reference model).
        let y = g.j.transpose() * (g.j * qddr + jdot_qdr + DVec3::new(0.0, 0.0, G));
        self.m_hat =
            (self.m_hat - self.gains.gamma * y.dot(s) * self.dt).clamp(0.0, self.gains.m_max);
        let f = |p: DVec3, w: DVec3| (-STIFFNESS * (p - target) - damping * w) / MASS;
        let (p1, w1) = (rm + 0.5 * self.dt * vm, vm + 0.5 * self.dt * am);
        self.reference = Some((rm + self.dt * w1, vm + self.dt * f(p1, w1)));
        tau.to_array()
    }
}
