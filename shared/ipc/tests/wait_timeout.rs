//! A timed wait on an event with no notifier returns within its timeout for every timeout,
//! including those below a microsecond. iceoryx2 0.10 turns a sub-microsecond timeout into a
//! zero `SO_RCVTIMEO`, which the kernel reads as "no timeout": before the fix the plant hung
//! forever in `recvfrom` when its controller died at the wrong moment.

use std::sync::mpsc;
use std::time::{Duration, Instant};

mod common;

use common::Pair;
use reach_ipc::transport::{ControllerPorts, PlantPorts, wait_event};

#[test]
fn timed_waits_below_a_microsecond_do_not_block() {
    let (tx, rx) = mpsc::channel();
    // The waits run on their own thread so that a regression fails the test instead of hanging it.
    std::thread::spawn(move || {
        let prefix = format!("waitto{}", std::process::id());
        let pair = Pair::open(&prefix);
        let plant = PlantPorts::open(&pair.plant).unwrap();
        let ctrl = ControllerPorts::open(&pair.controller).unwrap();
        let mut worst = Duration::ZERO;
        for timeout_ns in [0u64, 1, 500, 999, 1_000, 1_001, 50_000] {
            for _ in 0..20 {
                let t = Instant::now();
                let got = wait_event(&plant.torque_listener, timeout_ns).unwrap();
                assert!(!got, "no notifier sent anything");
                let got = wait_event(&ctrl.state_listener, timeout_ns).unwrap();
                assert!(!got, "no notifier sent anything");
                worst = worst.max(t.elapsed());
            }
        }
        // Leave nothing in /dev/shm: everything dropped, the domain released, then report.
        drop((plant, ctrl));
        pair.close();
        tx.send(worst).unwrap();
    });
    let worst = rx
        .recv_timeout(Duration::from_secs(30))
        .expect("a timed wait of at most 50 µs blocked for 30 s");
    assert!(worst < Duration::from_secs(5), "worst wait {worst:?}");
}
