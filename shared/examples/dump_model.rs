//! Prints the arm model's quantities for states read from stdin, one JSON object per line, for
//! the cross-check against an independent rigid-body library (`scripts/crosscheck_pinocchio.py`).
//!
//! Input lines: `q1 q2 q3 qd1 qd2 qd3 payload_kg`.

use std::io::BufRead;

use reach_shared::arm::{self, Arm, Geometry};
use reach_shared::glam::{DMat3, DVec3};

fn mat(m: &DMat3) -> Vec<Vec<f64>> {
    (0..3)
        .map(|r| (0..3).map(|c| m.col(c)[r]).collect())
        .collect()
}

fn main() {
    let stdin = std::io::stdin();
    for line in stdin.lock().lines() {
        let line = line.expect("stdin");
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|t| t.parse().expect("a number"))
            .collect();
        if v.len() != 7 {
            continue;
        }
        let q = [v[0], v[1], v[2]];
        let qd = [v[3], v[4], v[5]];
        let a = Arm::with_payload(v[6]);
        let g = Geometry::new(&q);
        let h = a.mass_matrix(&g);
        let h0 = a.h0(&g, &qd);
        let tau = DVec3::new(1.0, -2.0, 3.0);
        let qdd = a.forward_dynamics(&g, &qd, tau);
        let drift = Arm::drift(&g, &qd);
        let fk = arm::forward_kinematics(&q);
        println!(
            "{}",
            serde_json::json!({
                "H": mat(&h), "h0": h0.to_array(), "J": mat(&g.j), "A": drift.to_array(),
                "tip": fk.to_array(), "qdd": qdd.to_array(), "tau": tau.to_array(),
                "energy": a.energy(&arm::JointState { q, qd }),
            })
        );
    }
}
