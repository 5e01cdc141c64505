//! Benchmarks of the RBF kernels: inference (`forward_normalised`) and one EBP step
//! (`ebp_step`) at N = 1000, 5000 and 10000 centers, each against the plain first version
//! (`forward_plain`, `ebp_step_plain`).
//!
//! `cargo bench -p reach-shared --bench rbf`. The FLOPs per call (`RbfNetwork::forward_flops`,
//! `ebp_flops`) are printed before the measurements and given to criterion as the throughput, so
//! criterion's "thrpt" line is GFLOP/s ("Gelem/s") — the distance to the machine's floor.

use std::hint::black_box;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use reach_shared::control::AdaptConfig;
use reach_shared::rbf::{self, DIM, EbpRates, OUT, Precision, RbfNetwork, RbfParams};

const SIZES: [usize; 3] = [1000, 5000, 10_000];

/// A synthetic network on normalised data: centers uniform in [−2, 2]^10, weights in [−1, 1],
/// γ = 0.1 (so φ spans many orders of magnitude, as in a trained model), seeded.
fn network(n: usize) -> RbfNetwork {
    let mut r = ChaCha8Rng::seed_from_u64(n as u64);
    RbfNetwork::new(&RbfParams {
        centers: (0..n * DIM).map(|_| r.random_range(-2.0..2.0)).collect(),
        weights: (0..n * OUT).map(|_| r.random_range(-1.0..1.0)).collect(),
        bias: [0.0; OUT],
        gamma: 0.1,
        input_mean: [0.0; DIM],
        input_scale: [1.0; DIM],
        output_mean: [0.0; OUT],
        output_scale: [1.0; OUT],
        frame: Default::default(),
        yaw_scale: None,
    })
}

fn inputs() -> Vec<[f64; DIM]> {
    let mut r = ChaCha8Rng::seed_from_u64(99);
    (0..64)
        .map(|_| std::array::from_fn(|_| r.random_range(-1.5..1.5)))
        .collect()
}

/// The desired output of every benchmarked EBP step (normalised units).
const Y: [f64; OUT] = [0.3, -0.2, 0.1];

/// The next input of the cycle over `xs` (one shared cursor per benchmark group).
fn next<'a>(xs: &'a [[f64; DIM]], k: &mut usize) -> &'a [f64; DIM] {
    *k = (*k + 1) % xs.len();
    &xs[*k]
}

fn header() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        eprintln!(
            "rbf kernels: variant {}; FLOPs per call (FMA = 2, clamps not counted):",
            rbf::kernel_variant()
        );
        for n in SIZES {
            let net = network(n);
            eprintln!(
                "  N = {n:>6}: forward {:>9} FLOP, EBP step {:>9} FLOP",
                net.forward_flops(),
                net.ebp_flops()
            );
        }
    });
}

fn forward(c: &mut Criterion) {
    header();
    let xs = inputs();
    let mut g = c.benchmark_group("rbf_forward");
    for n in SIZES {
        let mut net = network(n);
        g.throughput(Throughput::Elements(net.forward_flops()));
        let mut k = 0;
        g.bench_with_input(BenchmarkId::new("plain", n), &n, |b, _| {
            b.iter(|| black_box(net.forward_plain(black_box(next(&xs, &mut k)))))
        });
        g.bench_with_input(BenchmarkId::new("fused", n), &n, |b, _| {
            b.iter(|| black_box(net.forward_normalised(black_box(next(&xs, &mut k)))))
        });
    }
    g.finish();
}

fn ebp(c: &mut Criterion) {
    header();
    let xs = inputs();
    // The service's step (weights and bias; centers and γ fixed) and the full SPEC §4 step.
    let rates = AdaptConfig::default().rates;
    let mut full = rates;
    (full.centers, full.gamma) = (1e-6, 1e-6);
    let mut g = c.benchmark_group("rbf_ebp");
    for n in SIZES {
        let mut net = network(n);
        g.throughput(Throughput::Elements(net.ebp_flops()));
        let mut k = 0;
        g.bench_with_input(BenchmarkId::new("plain", n), &n, |b, _| {
            b.iter(|| black_box(net.ebp_step_plain(black_box(next(&xs, &mut k)), &Y, &full)))
        });
        let mut net = network(n);
        g.bench_with_input(BenchmarkId::new("fused", n), &n, |b, _| {
            b.iter(|| black_box(net.ebp_step(black_box(next(&xs, &mut k)), &Y, &full)))
        });
        let mut net = network(n);
        g.throughput(Throughput::Elements(net.ebp_weights_flops()));
        g.bench_with_input(BenchmarkId::new("fused_weights_only", n), &n, |b, _| {
            b.iter(|| black_box(net.ebp_step(black_box(next(&xs, &mut k)), &Y, &rates)))
        });
    }
    g.finish();
}

/// The shipped model's inference and the service's EBP step (weights and bias, the shipped
/// rates), at its own size. `REACH_BENCH_MODEL=FILE` benches another model file instead (a
/// study variant against the shipped one, run after run in the same session).
fn shipped(c: &mut Criterion) {
    let path = std::env::var_os("REACH_BENCH_MODEL").map_or_else(
        || std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/default.safetensors"),
        std::path::PathBuf::from,
    );
    let model = match reach_shared::model::Model::load(&path) {
        Ok(m) => m,
        Err(e) => {
            eprintln!("rbf_shipped skipped: {}: {e}", path.display());
            return;
        }
    };
    let n = model.network().len();
    eprintln!("model {}: N = {n}", path.display());
    let xs = inputs();
    let rates = AdaptConfig::default().rates;
    let mut g = c.benchmark_group("rbf_shipped");
    let mut k = 0;
    // The forward pass and the service's step in f64, then in f32 (`--precision f32`, rows
    // suffixed `_f32`), same model, same run.
    for (p, sfx) in [(Precision::F64, ""), (Precision::F32, "_f32")] {
        let mut net = model.network().with_precision(p);
        g.throughput(Throughput::Elements(net.forward_flops()));
        g.bench_with_input(BenchmarkId::new(format!("forward{sfx}"), n), &n, |b, _| {
            b.iter(|| black_box(net.forward_normalised(black_box(next(&xs, &mut k)))))
        });
        g.throughput(Throughput::Elements(net.ebp_weights_flops()));
        let id = BenchmarkId::new(format!("ebp_weights_only{sfx}"), n);
        g.bench_with_input(id, &n, |b, _| {
            b.iter(|| black_box(net.ebp_step(black_box(next(&xs, &mut k)), &Y, &rates)))
        });
        if p == Precision::F64 {
            // The same step without the gain cap (`EbpRates::max_gain`): what the Σφ² pass costs.
            let uncapped = EbpRates {
                max_gain: [f64::INFINITY; 3],
                ..rates
            };
            let id = BenchmarkId::new("ebp_weights_only_uncapped", n);
            g.bench_with_input(id, &n, |b, _| {
                b.iter(|| black_box(net.ebp_step(black_box(next(&xs, &mut k)), &Y, &uncapped)))
            });
        }
    }
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .warm_up_time(std::time::Duration::from_millis(500))
        .measurement_time(std::time::Duration::from_secs(2));
    targets = forward, ebp, shipped
}
criterion_main!(benches);
