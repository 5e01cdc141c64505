//! The arm model checked by physics, not by its own numbers.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use reach_shared::arm::{self, Arm, Geometry, JointState, workspace};
use reach_shared::glam::{DMat3, DVec3};

fn random_state(rng: &mut ChaCha8Rng) -> JointState {
    let p = workspace::sample(|| rng.random::<f64>());
    let q = arm::inverse_kinematics(p).unwrap();
    let qd = [
        rng.random_range(-2.0..2.0),
        rng.random_range(-2.0..2.0),
        rng.random_range(-2.0..2.0),
    ];
    JointState { q, qd }
}

fn at(m: &DMat3, r: usize, c: usize) -> f64 {
    m.col(c)[r]
}

const PAYLOADS: [f64; 3] = [0.0, 1.0, 2.0];

#[test]
fn mass_matrix_is_symmetric_positive_definite() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for _ in 0..500 {
        let s = random_state(&mut rng);
        for p in PAYLOADS {
            let h = Arm::with_payload(p).mass_matrix(&Geometry::new(&s.q));
            for r in 0..3 {
                for c in 0..3 {
                    assert!((at(&h, r, c) - at(&h, c, r)).abs() < 1e-12);
                }
            }
            // Sylvester: leading minors positive.
            let m1 = at(&h, 0, 0);
            let m2 = m1 * at(&h, 1, 1) - at(&h, 0, 1) * at(&h, 1, 0);
            assert!(m1 > 0.0 && m2 > 0.0 && h.determinant() > 0.0, "{h:?}");
        }
    }
}

/// H from inverse dynamics columns: H e_j = ID(q, 0, e_j) − g(q).
#[test]
fn mass_matrix_matches_inverse_dynamics() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for _ in 0..200 {
        let s = random_state(&mut rng);
        for p in PAYLOADS {
            let arm = Arm::with_payload(p);
            let g = Geometry::new(&s.q);
            let h = arm.mass_matrix(&g);
            let grav = arm.gravity(&g);
            for j in 0..3 {
                let mut e = [0.0; 3];
                e[j] = 1.0;
                let col = arm.inverse_dynamics(&g, &[0.0; 3], &e) - grav;
                assert!((col - h.col(j)).length() < 1e-12, "{col} vs {}", h.col(j));
            }
        }
    }
}

fn dh_dq(arm: &Arm, q: &[f64; 3], k: usize) -> DMat3 {
    let eps = 1e-6;
    let mut qp = *q;
    let mut qm = *q;
    qp[k] += eps;
    qm[k] -= eps;
    (arm.mass_matrix(&Geometry::new(&qp)) - arm.mass_matrix(&Geometry::new(&qm))) * (0.5 / eps)
}

/// Christoffel symbols of H give C with C q̇ + g = h0, and Ḣ − 2C skew-symmetric.
#[test]
fn hdot_minus_2c_is_skew_and_h0_matches_christoffel() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..100 {
        let s = random_state(&mut rng);
        for p in PAYLOADS {
            let arm = Arm::with_payload(p);
            let d: [DMat3; 3] = [0, 1, 2].map(|k| dh_dq(&arm, &s.q, k));
            let mut c = [[0.0; 3]; 3];
            let mut hdot = [[0.0; 3]; 3];
            for i in 0..3 {
                for j in 0..3 {
                    for k in 0..3 {
                        c[i][j] +=
                            0.5 * (at(&d[k], i, j) + at(&d[j], i, k) - at(&d[i], j, k)) * s.qd[k];
                        hdot[i][j] += at(&d[k], i, j) * s.qd[k];
                    }
                }
            }
            for i in 0..3 {
                for j in 0..3 {
                    let a = hdot[i][j] - 2.0 * c[i][j];
                    let b = hdot[j][i] - 2.0 * c[j][i];
                    assert!((a + b).abs() < 1e-6, "not skew: {a} {b}");
                }
            }
            let g = Geometry::new(&s.q);
            let h0 = arm.h0(&g, &s.qd);
            let grav = arm.gravity(&g);
            for i in 0..3 {
                let cq: f64 = (0..3).map(|j| c[i][j] * s.qd[j]).sum();
                assert!((cq + grav[i] - h0[i]).abs() < 1e-6, "h0 mismatch");
            }
        }
    }
}

#[test]
fn energy_is_conserved_without_torque() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for _ in 0..5 {
        let s0 = random_state(&mut rng);
        for p in PAYLOADS {
            let arm = Arm::with_payload(p);
            let e0 = arm.energy(&s0);
            let mut s = s0;
            for _ in 0..2000 {
                s = arm.rk4_step(&s, [0.0; 3], 1e-3);
            }
            let e1 = arm.energy(&s);
            // Energies are tens of joules; RK4 at 1 ms keeps the drift far below a millijoule.
            assert!((e1 - e0).abs() < 1e-5, "energy drift {} J", e1 - e0);
        }
    }
}

#[test]
fn jacobian_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..500 {
        let s = random_state(&mut rng);
        let g = Geometry::new(&s.q);
        for k in 0..3 {
            let eps = 1e-6;
            let mut qp = s.q;
            let mut qm = s.q;
            qp[k] += eps;
            qm[k] -= eps;
            let fd = (arm::forward_kinematics(&qp) - arm::forward_kinematics(&qm)) / (2.0 * eps);
            assert!((fd - g.j.col(k)).length() < 1e-8);
        }
    }
}

/// A = J̇ q̇ = d/dt (J q̇) along q(t) = q + q̇ t with q̇ fixed.
#[test]
fn drift_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    for _ in 0..500 {
        let s = random_state(&mut rng);
        let qd = DVec3::from_array(s.qd);
        let eps = 1e-6;
        let shift = |h: f64| {
            let q = (DVec3::from_array(s.q) + h * qd).to_array();
            Geometry::new(&q).j * qd
        };
        let fd = (shift(eps) - shift(-eps)) / (2.0 * eps);
        let a = Arm::drift(&Geometry::new(&s.q), &s.qd);
        assert!((fd - a).length() < 1e-6, "{fd} vs {a}");
    }
}

#[test]
fn inverse_kinematics_inverts_forward_kinematics() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for _ in 0..10_000 {
        let p = workspace::sample(|| rng.random::<f64>());
        let q = arm::inverse_kinematics(p).unwrap();
        assert!(q[2] <= 0.0 && q[2] > -std::f64::consts::PI, "elbow down");
        let back = arm::forward_kinematics(&q);
        assert!((back - p).length() < 1e-12, "{p} -> {q:?} -> {back}");
        // And the other way round on the elbow-down branch.
        let q2 = arm::inverse_kinematics(back).unwrap();
        for i in 0..3 {
            assert!((q2[i] - q[i]).abs() < 1e-9);
        }
    }
    assert_eq!(
        arm::inverse_kinematics(DVec3::new(0.9, 0.0, 0.0)),
        Err(arm::IkError::OutOfReach)
    );
    assert_eq!(
        arm::inverse_kinematics(DVec3::new(0.0, 0.0, 0.5)),
        Err(arm::IkError::OnAxis)
    );
}

#[test]
fn forward_dynamics_inverts_inverse_dynamics() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    for _ in 0..500 {
        let s = random_state(&mut rng);
        let qdd = [
            rng.random_range(-5.0..5.0),
            rng.random_range(-5.0..5.0),
            rng.random_range(-5.0..5.0),
        ];
        for p in PAYLOADS {
            let arm = Arm::with_payload(p);
            let g = Geometry::new(&s.q);
            let tau = arm.inverse_dynamics(&g, &s.qd, &qdd);
            let back = arm.forward_dynamics(&g, &s.qd, tau);
            assert!((back - DVec3::from_array(qdd)).length() < 1e-10);
        }
    }
}

#[test]
fn zero_configuration_points_forward() {
    let tip = arm::forward_kinematics(&[0.0; 3]);
    assert!((tip - DVec3::new(0.8, 0.0, 0.0)).length() < 1e-15);
    // Positive q2 turns +x toward −z.
    let tip = arm::forward_kinematics(&[0.0, 0.1, 0.0]);
    assert!(tip.z < 0.0);
}

/// A point payload at the tip adds m J^T J to H and m g to the tip's gravity load.
#[test]
fn payload_enters_as_a_tip_point_mass() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for _ in 0..100 {
        let s = random_state(&mut rng);
        let g = Geometry::new(&s.q);
        let h0 = Arm::NOMINAL.mass_matrix(&g);
        let h1 = Arm::with_payload(1.0).mass_matrix(&g);
        let d = h1 - h0 - g.j.transpose() * g.j;
        assert!(d.abs_diff_eq(DMat3::ZERO, 1e-12));
        let dg = Arm::with_payload(1.0).gravity(&g) - Arm::NOMINAL.gravity(&g);
        let expect = g.j.transpose() * DVec3::new(0.0, 0.0, arm::G);
        assert!((dg - expect).length() < 1e-12);
    }
}
