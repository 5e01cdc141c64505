//! The machine block of the JSON summary, and the `--stress` load.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

use serde_json::{Value, json};

/// CPU model, cores, kernel, and whether this process may use SCHED_FIFO (tried on a scratch
/// thread, which then exits).
pub fn info() -> Value {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let model = cpuinfo
        .lines()
        .find_map(|l| l.strip_prefix("model name"))
        .and_then(|l| l.split_once(':'))
        .map_or("unknown".to_string(), |(_, v)| v.trim().to_string());
    let processors = cpuinfo
        .lines()
        .filter(|l| l.starts_with("processor"))
        .count();
    let online = std::thread::available_parallelism().map_or(0, |n| n.get());
    let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease")
        .map_or("unknown".to_string(), |s| s.trim().to_string());
    let fifo = std::thread::spawn(|| reach_ipc::rt::fifo(1))
        .join()
        .unwrap_or_else(|_| Err("the probe thread panicked".into()));
    let hypervisor = cpuinfo.contains(" hypervisor");
    json!({
        "cpu_model": model,
        "cores": processors,
        "cpus_available": online,
        "kernel": kernel,
        "virtual_machine": hypervisor,
        "fifo_available": fifo.is_ok(),
        "fifo_probe": match fifo { Ok(()) => "sched_setscheduler(SCHED_FIFO, 1) granted".to_string(), Err(e) => e },
        "sched_rt_runtime_us": std::fs::read_to_string("/proc/sys/kernel/sched_rt_runtime_us")
            .map_or(String::new(), |s| s.trim().to_string()),
        "preempt": std::fs::read_to_string("/sys/kernel/debug/sched/preempt")
            .map_or(String::new(), |s| s.trim().to_string()),
        "load_average_at_start": std::fs::read_to_string("/proc/loadavg")
            .map_or(String::new(), |s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" ")),
    })
}

/// Busy threads, one per CPU in `cpus`, each pinned there, streaming over its own 16 MiB buffer
/// (ALU and cache/memory pressure) until dropped.
pub struct Stress {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<u64>>,
}

impl Stress {
    pub fn start(cpus: &[usize]) -> Stress {
        let stop = Arc::new(AtomicBool::new(false));
        let threads = cpus
            .iter()
            .map(|&cpu| {
                let stop = stop.clone();
                std::thread::spawn(move || {
                    let _ = reach_ipc::rt::pin(cpu);
                    let mut buf = vec![1u64; 2 << 20];
                    let mut acc = 0u64;
                    while !stop.load(Ordering::Relaxed) {
                        for chunk in buf.chunks_mut(4096) {
                            for v in chunk.iter_mut() {
                                *v = v.wrapping_mul(6364136223846793005).wrapping_add(acc);
                                acc ^= *v >> 7;
                            }
                        }
                        acc = std::hint::black_box(acc);
                    }
                    acc
                })
            })
            .collect();
        Stress { stop, threads }
    }
}

impl Drop for Stress {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}
