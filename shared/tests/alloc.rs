//! Inference and the EBP update allocate nothing: a counting global allocator around the
//! controller's per-sample calls (compute, then adapt) on an adapting RBF network.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

use reach_shared::control::{AdaptConfig, Controller};
use reach_shared::rbf::{RbfNetwork, RbfParams};
use reach_shared::runner::{PlantOptions, Runner};
use reach_shared::scenario::Scenario;

struct Counting;

static ALLOCS: AtomicU64 = AtomicU64::new(0);

// SAFETY: forwards every call to the system allocator unchanged; only counts allocations.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: ptr came from System.alloc with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn network(n: usize) -> RbfNetwork {
    // A deterministic synthetic network (the shape of a trained one).
    let mut s = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    };
    RbfNetwork::new(&RbfParams {
        centers: (0..n * 10).map(|_| next() * 2.0).collect(),
        weights: (0..n * 3).map(|_| next() * 0.1).collect(),
        bias: [0.0, 0.5, 0.1],
        gamma: 0.05,
        input_mean: [0.0, -0.3, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 650.0],
        input_scale: [0.8, 0.6, 0.6, 1.0, 1.0, 1.0, 0.3, 0.3, 0.3, 115.0],
        output_mean: [0.0, -20.0, -5.0],
        output_scale: [5.0, 20.0, 8.0],
        frame: Default::default(),
        yaw_scale: None,
    })
}

#[test]
fn compute_and_adapt_allocate_nothing() {
    let sc = Scenario::parse(
        "rate_hz = 1000\nstart = [0.4, 0.0, -0.2]\nadapt = true\n[[move]]\ntarget = [0.45, 0.1, -0.1]\n\
         damping = 500\npayload_kg = 1.0\ntimeout_s = 0.5\n",
    )
    .unwrap();
    let mut runner = Runner::new(sc, PlantOptions::default());
    let mut ctrl = Controller::rbf(network(2000), AdaptConfig::default());
    // Warm up (nothing is lazily allocated, but be fair), then count.
    let mut samples = Vec::with_capacity(600);
    while let Some(s) = runner.observe() {
        samples.push(s);
        let out = ctrl.compute(&s);
        runner.apply(out.tau, false);
    }
    assert!(samples.len() > 400);
    let mut ctrl = Controller::rbf(network(2000), AdaptConfig::default());
    let before = ALLOCS.load(Ordering::Relaxed);
    let mut steps = 0;
    for s in &samples {
        let out = ctrl.compute(s);
        std::hint::black_box(out);
        if let reach_shared::control::AdaptOutcome::Stepped { .. } = ctrl.adapt(s) {
            steps += 1;
        }
    }
    let after = ALLOCS.load(Ordering::Relaxed);
    assert!(steps > 400, "EBP ran {steps} times");
    assert_eq!(after - before, 0, "allocations on the per-sample path");
}
