//! Benchmarks of the arm model and the in-process closed loop.
//!
//! `cargo bench -p reach-shared --bench arm`: prints the teacher closed loop's speed as a multiple
//! of real time (1 kHz, one core), and the 3×3 kernels in glam against nalgebra (the reason the
//! model uses glam).

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use reach_shared::arm::{self, Arm, Geometry, JointState};
use reach_shared::control::Controller;
use reach_shared::glam::{DMat3, DVec3};
use reach_shared::runner::PlantOptions;
use reach_shared::scenario::Scenario;
use reach_shared::sim;

fn fig3() -> Scenario {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/fig3.toml"
    ))
    .expect("scenarios/fig3.toml");
    Scenario::parse(&text).expect("valid")
}

fn closed_loop(c: &mut Criterion) {
    let sc = fig3();
    // One line that states the figure the issue asks for: simulated seconds per wall second.
    let mut best = f64::INFINITY;
    let mut sim_s = 0.0;
    for _ in 0..5 {
        let mut ctrl = Controller::teacher();
        let t = Instant::now();
        let r = sim::simulate(
            &sc,
            &mut ctrl,
            PlantOptions::default(),
            |_| Ok::<(), ()>(()),
        )
        .unwrap();
        best = best.min(t.elapsed().as_secs_f64());
        sim_s = r.sim_time_s;
    }
    println!(
        "teacher closed loop, fig3 ({sim_s:.2} s at 1 kHz, no log): best of 5 {:.1} ms = {:.0}x real time",
        best * 1e3,
        sim_s / best
    );
    let mut g = c.benchmark_group("closed_loop");
    g.sample_size(10);
    g.bench_function("teacher_fig3", |b| {
        b.iter(|| {
            let mut ctrl = Controller::teacher();
            sim::simulate(
                &sc,
                &mut ctrl,
                PlantOptions::default(),
                |_| Ok::<(), ()>(()),
            )
            .unwrap()
        })
    });
    g.finish();
}

fn model(c: &mut Criterion) {
    let q = arm::inverse_kinematics(DVec3::new(0.4, 0.1, -0.2)).unwrap();
    let s = JointState {
        q,
        qd: [0.3, -0.4, 0.5],
    };
    let a = Arm::with_payload(1.0);
    c.bench_function("rk4_step", |b| {
        b.iter(|| a.rk4_step(black_box(&s), [1.0, 2.0, 3.0], 1e-3))
    });
    c.bench_function("teacher_torque", |b| {
        b.iter(|| {
            reach_shared::teacher::torque(
                &Arm::NOMINAL,
                black_box(&s.q),
                black_box(&s.qd),
                DVec3::new(0.5, 0.0, 0.0),
                450.0,
            )
        })
    });
    let g = Geometry::new(&q);
    c.bench_function("mass_matrix", |b| b.iter(|| a.mass_matrix(black_box(&g))));
}

/// The 3×3 work of the model (J⁻¹ F, Jᵀ J products, an SPD solve) in glam and nalgebra.
fn glam_vs_nalgebra(c: &mut Criterion) {
    let jg = DMat3::from_cols(
        DVec3::new(0.1, 0.5, 0.0),
        DVec3::new(-0.3, 0.1, 0.4),
        DVec3::new(-0.2, 0.05, 0.3),
    );
    let vg = DVec3::new(1.0, 2.0, 3.0);
    let jn = nalgebra::Matrix3::new(0.1, -0.3, -0.2, 0.5, 0.1, 0.05, 0.0, 0.4, 0.3);
    let vn = nalgebra::Vector3::new(1.0, 2.0, 3.0);
    let mut g = c.benchmark_group("3x3");
    g.bench_function("glam_inverse_mul", |b| {
        b.iter(|| black_box(jg).inverse() * black_box(vg))
    });
    g.bench_function("nalgebra_inverse_mul", |b| {
        b.iter(|| black_box(jn).try_inverse().unwrap() * black_box(vn))
    });
    g.bench_function("glam_jtj", |b| {
        b.iter(|| black_box(jg).transpose() * black_box(jg))
    });
    g.bench_function("nalgebra_jtj", |b| {
        b.iter(|| black_box(jn).transpose() * black_box(jn))
    });
    let hg = jg.transpose() * jg + DMat3::IDENTITY;
    let hn = jn.transpose() * jn + nalgebra::Matrix3::identity();
    g.bench_function("glam_spd_solve", |b| {
        b.iter(|| arm::solve_spd(black_box(&hg), black_box(vg)))
    });
    g.bench_function("nalgebra_cholesky_solve", |b| {
        b.iter(|| black_box(hn).cholesky().unwrap().solve(&black_box(vn)))
    });
    g.finish();
}

criterion_group!(benches, closed_loop, model, glam_vs_nalgebra);
criterion_main!(benches);
