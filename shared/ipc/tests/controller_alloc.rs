//! The controller's per-sample path allocates nothing after start-up, the transport included.
//!
//! A counting global allocator counts allocations made by the test thread while it runs the
//! controller side of the loop (`ControllerLoop::wait` + `serve`: receive state → compute →
//! loan/send torque → notify → adapt). The plant side (a `Runner` publishing state through real
//! iceoryx2 ports in the same process) runs outside the counted window.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

use common::Pair;
use reach_ipc::controller_loop::{ControllerLoop, LoopConfig, Served};
use reach_ipc::transport::{self, ControllerPorts, PlantPorts};
use reach_ipc::wait::WaitMode;
use reach_shared::control::{AdaptConfig, Controller};
use reach_shared::msg::state_flags;
use reach_shared::rbf::{Precision, RbfNetwork, RbfParams};
use reach_shared::runner::{PlantOptions, Runner};
use reach_shared::scenario::Scenario;

struct Counting;

static ALLOCS: AtomicU64 = AtomicU64::new(0);
thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn note() {
    if COUNTING.with(|c| c.get()) {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: forwards every call to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(p, l, n) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(p, l) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn counted<R>(f: impl FnOnce() -> R) -> (R, u64) {
    let before = ALLOCS.load(Ordering::Relaxed);
    COUNTING.with(|c| c.set(true));
    let r = f();
    COUNTING.with(|c| c.set(false));
    (r, ALLOCS.load(Ordering::Relaxed) - before)
}

const SCENARIO: &str = "rate_hz = 1000\nstart = [0.40, 0.00, -0.20]\nadapt = true\n\
    [[move]]\ntarget = [0.45, 0.10, -0.10]\ndamping = 450\ntimeout_s = 5.0\n";

/// A deterministic synthetic network (N centers around the scenario's states).
fn network(n: usize) -> RbfNetwork {
    let mut seed = 0x2545_f491_4f6c_dd1du64;
    let mut r = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    RbfNetwork::new(&RbfParams {
        centers: (0..n * 10).map(|_| r()).collect(),
        weights: (0..n * 3).map(|_| r()).collect(),
        bias: [0.0; 3],
        gamma: 0.2,
        input_mean: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 650.0],
        input_scale: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.1, 0.1, 0.1, 200.0],
        output_mean: [0.0, 20.0, 5.0],
        output_scale: [10.0, 10.0, 10.0],
        frame: Default::default(),
        yaw_scale: None,
    })
}

fn run(ctrl: &mut Controller, mode: WaitMode, tag: &str) {
    let prefix = format!("alloc{}{tag}", std::process::id());
    let pair = Pair::open(&prefix);
    let plant = PlantPorts::open(&pair.plant).unwrap();
    let cports = ControllerPorts::open(&pair.controller).unwrap();
    let mut lp = ControllerLoop::new(
        cports,
        LoopConfig {
            wait: mode,
            ..LoopConfig::default()
        },
        7,
    );
    let mut runner = Runner::new(Scenario::parse(SCENARIO).unwrap(), PlantOptions::default());

    let mut total = 0u64;
    let mut ebp_before = 0;
    for i in 0..600 {
        // Plant side, not counted.
        let mut s = runner.observe().expect("the move lasts 5 s");
        s.send_ns = reach_ipc::clock::now_ns();
        transport::publish(&plant.state, s).unwrap();
        plant.state_notifier.notify().unwrap();
        // Controller side, counted after the warm-up (first connections are made lazily).
        let (served, n) = counted(|| {
            lp.wait(10_000_000).unwrap();
            lp.serve(ctrl).unwrap()
        });
        assert_eq!(
            served,
            Served::Torque {
                seq: i,
                new_plant: i == 0
            }
        );
        if i == 100 {
            ebp_before = ctrl.counters().ebp_steps;
        }
        if i >= 100 {
            total += n;
        }
        // Plant side again: take the torque and integrate.
        let (t, _) = transport::receive_newest(&plant.torque).unwrap();
        let t = t.expect("torque k arrived");
        assert_eq!(t.seq, i);
        runner.apply(t.tau, false);
        assert!(s.flags & state_flags::ADAPT != 0);
    }
    assert_eq!(
        total, 0,
        "{tag}: {total} allocations in 500 controller iterations"
    );
    if ctrl.network().is_some() {
        assert!(
            ctrl.counters().ebp_steps > ebp_before,
            "{tag}: the EBP update must have run in the counted window"
        );
    }
    drop(lp);
    drop(plant);
    pair.close();
    let fp = transport::file_prefix(&prefix);
    let left: Vec<_> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(&fp))
        .collect();
    assert!(left.is_empty(), "{tag}: left in /dev/shm: {left:?}");
}

#[test]
fn controller_loop_allocates_nothing() {
    for (mode, m) in [
        (WaitMode::Event, "e"),
        (WaitMode::Spin, "s"),
        (WaitMode::Hybrid, "h"),
    ] {
        let mut teacher = Controller::teacher();
        run(&mut teacher, mode, &format!("t{m}"));
        let mut rbf = Controller::rbf(network(200), AdaptConfig::default());
        run(&mut rbf, mode, &format!("r{m}"));
        // `--precision f32`: the f32 kernel on the mirror of the centers, made at setup.
        let net32 = network(200).with_precision(Precision::F32);
        let mut rbf32 = Controller::rbf(net32, AdaptConfig::default());
        run(&mut rbf32, mode, &format!("f{m}"));
    }
}
