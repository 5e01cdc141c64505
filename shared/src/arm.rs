//! The 3-DOF arm of SPEC §1: kinematics, Jacobian, drift, inertia matrix, h0, forward dynamics,
//! elbow-down inverse kinematics, the tip payload and the RK4 integrator with zero-order-hold torque.
//!
//! The dynamics are a recursive Newton–Euler pass written out for this chain in world coordinates
//! (joints 1 and 2 share the shoulder, joint 3 is the elbow); the inertia matrix comes from the
//! body Jacobians, H = Σ m Jcᵀ Jc + Jωᵀ I Jω. Both are checked by physics in the tests (symmetry
//! and positive definiteness, Ḣ − 2C skew, energy, finite-difference Jacobians) and against
//! Pinocchio in `scripts/crosscheck_pinocchio.py`.
//!
//! glam's `DVec3`/`DMat3` are used: for fixed 3×3 work they are plain stack values with no
//! dimension bookkeeping, and measured faster than nalgebra's `Matrix3` in `benches` (see
//! docs/architecture.md).

use glam::{DMat3, DVec3};

use crate::math::{cos, sin};

/// Gravity, m/s², along −z.
pub const G: f64 = 9.81;
/// Link lengths, m.
pub const L1: f64 = 0.4;
pub const L2: f64 = 0.4;
/// Link masses, kg.
pub const M1: f64 = 5.0;
pub const M2: f64 = 5.0;
/// Torque limit per joint, Nm.
pub const TAU_MAX: f64 = 80.0;

/// Uniform-rod inertia about its centre, across the rod: m L² / 12.
const K1: f64 = M1 * L1 * L1 / 12.0;
const K2: f64 = M2 * L2 * L2 / 12.0;

/// The arm with a point payload at the tip (kg). The links are fixed by SPEC §1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Arm {
    pub payload: f64,
}

impl Default for Arm {
    fn default() -> Self {
        Self::NOMINAL
    }
}

/// Joint-space state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointState {
    pub q: [f64; 3],
    pub qd: [f64; 3],
}

/// Everything about one configuration that the law and the dynamics need, computed once.
#[derive(Debug, Clone, Copy)]
pub struct Geometry {
    /// Joint axes in world coordinates (a2 = a3).
    pub a1: DVec3,
    pub a2: DVec3,
    /// Unit directions of the upper arm and forearm.
    pub u1: DVec3,
    pub u2: DVec3,
    /// Elbow and tip positions.
    pub elbow: DVec3,
    pub tip: DVec3,
    /// Tip Jacobian, columns per joint.
    pub j: DMat3,
}

impl Geometry {
    pub fn new(q: &[f64; 3]) -> Self {
        let (s1, c1) = (sin(q[0]), cos(q[0]));
        let (s2, c2) = (sin(q[1]), cos(q[1]));
        let q23 = q[1] + q[2];
        let (s23, c23) = (sin(q23), cos(q23));
        let a1 = DVec3::Z;
        let a2 = DVec3::new(-s1, c1, 0.0);
        let u1 = DVec3::new(c1 * c2, s1 * c2, -s2);
        let u2 = DVec3::new(c1 * c23, s1 * c23, -s23);
        let elbow = L1 * u1;
        let tip = elbow + L2 * u2;
        let j = DMat3::from_cols(a1.cross(tip), a2.cross(tip), a2.cross(tip - elbow));
        Self {
            a1,
            a2,
            u1,
            u2,
            elbow,
            tip,
            j,
        }
    }
}

/// Inertia of a thin rod along unit `u` applied to `w`: k (w − u (u·w)).
#[inline]
fn rod_inertia(k: f64, u: DVec3, w: DVec3) -> DVec3 {
    k * (w - u * u.dot(w))
}

/// The outcome of one recursive Newton–Euler pass.
struct Rnea {
    tau: DVec3,
    /// Tip acceleration in world coordinates (with the base acceleration included).
    tip_acc: DVec3,
}

impl Arm {
    pub const NOMINAL: Arm = Arm { payload: 0.0 };

    pub fn with_payload(payload: f64) -> Self {
        Arm { payload }
    }

    /// Recursive Newton–Euler: joint torques for (q̇, q̈) with base acceleration `a0`
    /// ((0, 0, g) for gravity, zero to leave it out).
    fn rnea(&self, g: &Geometry, qd: &[f64; 3], qdd: &[f64; 3], a0: DVec3) -> Rnea {
        let Geometry {
            a1,
            a2,
            u1,
            u2,
            elbow,
            tip,
            ..
        } = *g;
        // Link 0 (yaw, massless), link 1 (upper arm), link 2 (forearm).
        let w0 = a1 * qd[0];
        let wd0 = a1 * qdd[0];
        let w1 = w0 + a2 * qd[1];
        let wd1 = wd0 + a2 * qdd[1] + w0.cross(a2 * qd[1]);
        let w2 = w1 + a2 * qd[2];
        let wd2 = wd1 + a2 * qdd[2] + w1.cross(a2 * qd[2]);

        // Linear accelerations: shoulder at the origin, points on the upper arm, then the forearm.
        let acc1 = |p: DVec3| a0 + wd1.cross(p) + w1.cross(w1.cross(p));
        let c1 = 0.5 * L1 * u1;
        let ac1 = acc1(c1);
        let ae = acc1(elbow);
        let acc2 = |p: DVec3| {
            let r = p - elbow;
            ae + wd2.cross(r) + w2.cross(w2.cross(r))
        };
        let c2 = elbow + 0.5 * L2 * u2;
        let ac2 = acc2(c2);
        let at = acc2(tip);

        // Backward pass: forces and moments about each joint.
        let f2c = M2 * ac2;
        let ft = self.payload * at;
        let f2 = f2c + ft;
        let n2 = rod_inertia(K2, u2, wd2)
            + w2.cross(rod_inertia(K2, u2, w2))
            + (c2 - elbow).cross(f2c)
            + (tip - elbow).cross(ft);
        let f1c = M1 * ac1;
        let n1 = rod_inertia(K1, u1, wd1)
            + w1.cross(rod_inertia(K1, u1, w1))
            + c1.cross(f1c)
            + n2
            + elbow.cross(f2);
        Rnea {
            tau: DVec3::new(a1.dot(n1), a2.dot(n1), a2.dot(n2)),
            tip_acc: at,
        }
    }

    /// h0(q, q̇): Coriolis, centrifugal and gravity torques (eq. 3).
    pub fn h0(&self, g: &Geometry, qd: &[f64; 3]) -> DVec3 {
        self.rnea(g, qd, &[0.0; 3], DVec3::new(0.0, 0.0, G)).tau
    }

    /// Gravity torques alone.
    pub fn gravity(&self, g: &Geometry) -> DVec3 {
        self.h0(g, &[0.0; 3])
    }

    /// Inverse dynamics τ = H q̈ + h0.
    pub fn inverse_dynamics(&self, g: &Geometry, qd: &[f64; 3], qdd: &[f64; 3]) -> DVec3 {
        self.rnea(g, qd, qdd, DVec3::new(0.0, 0.0, G)).tau
    }

    /// The drift A = J̇ q̇: the tip acceleration with q̈ = 0 and no gravity (eq. 6).
    pub fn drift(g: &Geometry, qd: &[f64; 3]) -> DVec3 {
        // The tip acceleration does not depend on masses; the nominal arm serves.
        Arm::NOMINAL.rnea(g, qd, &[0.0; 3], DVec3::ZERO).tip_acc
    }

    /// The joint-space inertia matrix H(q), symmetric positive definite.
    pub fn mass_matrix(&self, g: &Geometry) -> DMat3 {
        let Geometry {
            a1,
            a2,
            u1,
            u2,
            elbow,
            tip: _,
            j,
        } = *g;
        let c1 = 0.5 * L1 * u1;
        let c2 = elbow + 0.5 * L2 * u2;
        // Centre-of-mass Jacobians.
        let jc1 = DMat3::from_cols(a1.cross(c1), a2.cross(c1), DVec3::ZERO);
        let jc2 = DMat3::from_cols(a1.cross(c2), a2.cross(c2), a2.cross(c2 - elbow));
        // Rotational parts: Jωᵀ I Jω with Jω1 = [a1 a2 0], Jω2 = [a1 a2 a2].
        let i1a1 = rod_inertia(K1, u1, a1);
        let i1a2 = rod_inertia(K1, u1, a2);
        let i2a1 = rod_inertia(K2, u2, a1);
        let i2a2 = rod_inertia(K2, u2, a2);
        let r11 = a1.dot(i1a1) + a1.dot(i2a1);
        let r12 = a1.dot(i1a2) + a1.dot(i2a2);
        let r22 = a2.dot(i1a2) + a2.dot(i2a2);
        let r13 = a1.dot(i2a2);
        let r23 = a2.dot(i2a2);
        let r33 = r23;
        let rot = DMat3::from_cols(
            DVec3::new(r11, r12, r13),
            DVec3::new(r12, r22, r23),
            DVec3::new(r13, r23, r33),
        );
        let lin = M1 * jc1.transpose() * jc1 + M2 * jc2.transpose() * jc2;
        let pay = self.payload * j.transpose() * j;
        rot + lin + pay
    }

    /// Forward dynamics: q̈ = H⁻¹ (τ − h0).
    pub fn forward_dynamics(&self, g: &Geometry, qd: &[f64; 3], tau: DVec3) -> DVec3 {
        let h = self.mass_matrix(g);
        let rhs = tau - self.h0(g, qd);
        solve_spd(&h, rhs)
    }

    /// Kinetic + potential energy (potential zero at z = 0).
    pub fn energy(&self, s: &JointState) -> f64 {
        let g = Geometry::new(&s.q);
        let qd = DVec3::from_array(s.qd);
        let kin = 0.5 * qd.dot(self.mass_matrix(&g) * qd);
        let c1 = 0.5 * L1 * g.u1;
        let c2 = g.elbow + 0.5 * L2 * g.u2;
        let pot = G * (M1 * c1.z + M2 * c2.z + self.payload * g.tip.z);
        kin + pot
    }

    /// One RK4 step of length `dt` with τ held constant (zero-order hold).
    pub fn rk4_step(&self, s: &JointState, tau: [f64; 3], dt: f64) -> JointState {
        let tau = DVec3::from_array(tau);
        let f = |q: DVec3, qd: DVec3| -> (DVec3, DVec3) {
            let qa = q.to_array();
            let qda = qd.to_array();
            let g = Geometry::new(&qa);
            (qd, self.forward_dynamics(&g, &qda, tau))
        };
        let q0 = DVec3::from_array(s.q);
        let v0 = DVec3::from_array(s.qd);
        let (k1q, k1v) = f(q0, v0);
        let (k2q, k2v) = f(q0 + 0.5 * dt * k1q, v0 + 0.5 * dt * k1v);
        let (k3q, k3v) = f(q0 + 0.5 * dt * k2q, v0 + 0.5 * dt * k2v);
        let (k4q, k4v) = f(q0 + dt * k3q, v0 + dt * k3v);
        let q = q0 + (dt / 6.0) * (k1q + 2.0 * k2q + 2.0 * k3q + k4q);
        let qd = v0 + (dt / 6.0) * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
        JointState {
            q: q.to_array(),
            qd: qd.to_array(),
        }
    }

    /// Tip acceleration r̈ = J q̈ + A produced by torque `tau` at state `s` (a perfect accelerometer).
    pub fn tip_acceleration(&self, s: &JointState, tau: [f64; 3]) -> DVec3 {
        let g = Geometry::new(&s.q);
        let qdd = self.forward_dynamics(&g, &s.qd, DVec3::from_array(tau));
        g.j * qdd + Arm::drift(&g, &s.qd)
    }
}

/// Solves H x = b for a symmetric positive definite 3×3 H by Cholesky (no pivoting needed).
pub fn solve_spd(h: &DMat3, b: DVec3) -> DVec3 {
    let a = |r: usize, c: usize| h.col(c)[r];
    let l11 = crate::math::sqrt(a(0, 0));
    let l21 = a(1, 0) / l11;
    let l31 = a(2, 0) / l11;
    let l22 = crate::math::sqrt(a(1, 1) - l21 * l21);
    let l32 = (a(2, 1) - l31 * l21) / l22;
    let l33 = crate::math::sqrt(a(2, 2) - l31 * l31 - l32 * l32);
    // Forward: L y = b.
    let y1 = b.x / l11;
    let y2 = (b.y - l21 * y1) / l22;
    let y3 = (b.z - l31 * y1 - l32 * y2) / l33;
    // Backward: Lᵀ x = y.
    let x3 = y3 / l33;
    let x2 = (y2 - l32 * x3) / l22;
    let x1 = (y1 - l21 * x2 - l31 * x3) / l11;
    DVec3::new(x1, x2, x3)
}

/// Forward kinematics: the tip position r = f(q).
pub fn forward_kinematics(q: &[f64; 3]) -> DVec3 {
    Geometry::new(q).tip
}

/// Why a point has no elbow-down solution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IkError {
    /// Farther than L1 + L2 or nearer than |L1 − L2| from the shoulder.
    OutOfReach,
    /// On the z axis: the yaw angle is undefined.
    OnAxis,
}

/// Elbow-down inverse kinematics (q3 ∈ (−π, 0]).
pub fn inverse_kinematics(r: DVec3) -> Result<[f64; 3], IkError> {
    let rho = crate::math::sqrt(r.x * r.x + r.y * r.y);
    if rho < 1e-9 {
        return Err(IkError::OnAxis);
    }
    let d2 = rho * rho + r.z * r.z;
    let c3 = (d2 - L1 * L1 - L2 * L2) / (2.0 * L1 * L2);
    if !(-1.0..=1.0).contains(&c3) {
        return Err(IkError::OutOfReach);
    }
    let q1 = crate::math::atan2(r.y, r.x);
    let q3 = -crate::math::acos(c3);
    // In the arm's plane: ρ = L1 c2 + L2 c23, −z = L1 s2 + L2 s23.
    let q2 = crate::math::atan2(-r.z, rho) - crate::math::atan2(L2 * sin(q3), L1 + L2 * cos(q3));
    Ok([q1, q2, q3])
}

/// Workspace of SPEC §1 for targets and starts.
pub mod workspace {
    use glam::DVec3;

    pub const X_MIN: f64 = 0.05;
    pub const R_MIN: f64 = 0.2;
    pub const R_MAX: f64 = 0.75;
    pub const AXIS_MIN: f64 = 0.1;

    /// Why a point is outside the workspace.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum Outside {
        NotFinite,
        XTooSmall,
        TooNear,
        TooFar,
        NearAxis,
    }

    impl Outside {
        pub fn describe(self) -> &'static str {
            match self {
                Outside::NotFinite => "is not a finite number",
                Outside::XTooSmall => "has x <= 0.05 m (the workspace is the front half ball)",
                Outside::TooNear => "is nearer than 0.2 m to the shoulder",
                Outside::TooFar => "is farther than 0.75 m from the shoulder",
                Outside::NearAxis => "is within 0.1 m of the z axis",
            }
        }
    }

    pub fn check(r: DVec3) -> Result<(), Outside> {
        if !r.is_finite() {
            return Err(Outside::NotFinite);
        }
        if r.x <= X_MIN {
            return Err(Outside::XTooSmall);
        }
        let n = crate::math::sqrt(r.dot(r));
        if n < R_MIN {
            return Err(Outside::TooNear);
        }
        if n > R_MAX {
            return Err(Outside::TooFar);
        }
        if crate::math::sqrt(r.x * r.x + r.y * r.y) < AXIS_MIN {
            return Err(Outside::NearAxis);
        }
        Ok(())
    }

    pub fn contains(r: DVec3) -> bool {
        check(r).is_ok()
    }

    /// A uniformly distributed workspace point from a uniform source in [0, 1).
    pub fn sample(mut uniform: impl FnMut() -> f64) -> DVec3 {
        loop {
            let p = DVec3::new(
                uniform() * R_MAX,
                (2.0 * uniform() - 1.0) * R_MAX,
                (2.0 * uniform() - 1.0) * R_MAX,
            );
            if contains(p) {
                return p;
            }
        }
    }
}
