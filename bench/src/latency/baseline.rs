//! The baselines: the same loop as `reach-plant` ↔ `reach-controller run`, over UDP on loopback
//! (two processes) and over an in-process spin-polled slot (two threads, the floor).
//!
//! Same pacing (absolute deadlines T_k = T_0 + k·P, `clock_nanosleep(TIMER_ABSTIME)` to 100 µs
//! before T_k, then a spin), the same physics (`Runner` on the same scenario), the same samples
//! (the 224-byte `StateSample`, the 80-byte `TorqueSample`), the same controller work
//! (`Controller::compute`, send, then `Controller::adapt` on the same model) and the same
//! deadline rule as the plant (a torque not there by `send_ns + D` is a miss; the held torque
//! is applied).

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering, fence};
use std::time::Duration;

use reach_ipc::clock::{now_ns, sleep_then_spin_until_ns};
use reach_shared::control::{AdaptOutcome, Controller};
use reach_shared::msg::{PROTOCOL_VERSION, StateSample, TorqueSample, state_flags};
use reach_shared::runner::{PlantOptions, Runner};
use reach_shared::scenario::Scenario;

use super::hist::Metrics;

const STATE_WORDS: usize = 28;
const TORQUE_WORDS: usize = 10;
const _: () = assert!(size_of::<StateSample>() == STATE_WORDS * 8);
const _: () = assert!(size_of::<TorqueSample>() == TORQUE_WORDS * 8);

fn state_to_words(s: &StateSample) -> [u64; STATE_WORDS] {
    // SAFETY: StateSample is #[repr(C)], 224 bytes (asserted above) of u64/f64/u32 fields with no
    // padding; reading it as 28 u64 words reads initialised bytes only.
    unsafe { core::mem::transmute::<StateSample, [u64; STATE_WORDS]>(*s) }
}

fn state_from_words(w: [u64; STATE_WORDS]) -> StateSample {
    // SAFETY: same size (asserted); every field is an integer or a float, for which every bit
    // pattern is a valid value.
    unsafe { core::mem::transmute::<[u64; STATE_WORDS], StateSample>(w) }
}

fn torque_to_words(t: &TorqueSample) -> [u64; TORQUE_WORDS] {
    // SAFETY: TorqueSample is #[repr(C)], 80 bytes (asserted) of u64/f64/u32 fields, no padding.
    unsafe { core::mem::transmute::<TorqueSample, [u64; TORQUE_WORDS]>(*t) }
}

fn torque_from_words(w: [u64; TORQUE_WORDS]) -> TorqueSample {
    // SAFETY: same size; integers and floats only, every bit pattern valid.
    unsafe { core::mem::transmute::<[u64; TORQUE_WORDS], TorqueSample>(w) }
}

fn state_bytes(s: &StateSample) -> [u8; 224] {
    // SAFETY: as `state_to_words`: 224 initialised bytes, no padding.
    unsafe { core::mem::transmute::<StateSample, [u8; 224]>(*s) }
}

/// The plant side of one baseline transport.
pub trait PlantLink {
    fn send(&mut self, s: &StateSample);
    /// Waits for torque `seq` until CLOCK_MONOTONIC `deadline` ns; `None` on a miss.
    fn recv(&mut self, seq: u64, deadline: u64) -> Option<TorqueSample>;
}

/// What the plant side of a baseline measured.
pub struct PlantResult {
    pub metrics: Metrics,
    pub samples: u64,
    pub misses: u64,
    pub late_period_starts: u64,
}

/// The plant loop (the structure of `reach-plant`'s loop, without the log writer and the safe
/// hold): `samples` periods of `scenario` or until it ends, then a state marked LAST.
pub fn run_plant<L: PlantLink>(
    link: &mut L,
    scenario: &Scenario,
    samples: u64,
    deadline_ns: u64,
    spin_margin_ns: u64,
) -> PlantResult {
    let mut runner = Runner::new(scenario.clone(), PlantOptions::default());
    let p = (1e9 / scenario.rate_hz).round() as u64;
    let mut m = Metrics::new(p);
    let (mut misses, mut late, mut n) = (0u64, 0u64, 0u64);
    let mut last_tau = [0.0; 3];
    let mut have_tau = false;
    let mut last_state = StateSample::ZERO;
    let t0 = now_ns() + p;
    while n < samples {
        let k = runner.sample_index();
        let tk = t0 + k * p;
        sleep_then_spin_until_ns(tk, spin_margin_ns);
        let woke = now_ns();
        m.wake(tk, woke);
        if woke > tk + p {
            late += 1;
        }
        let Some(mut s) = runner.observe() else {
            break;
        };
        s.send_ns = now_ns();
        link.send(&s);
        last_state = s;
        let tau = match link.recv(s.seq, s.send_ns + deadline_ns) {
            Some(t) => {
                m.answered(s.send_ns, now_ns(), &t);
                have_tau = true;
                Some(t.tau)
            }
            None => None,
        };
        let row = match tau {
            Some(t) => runner.apply(t, false),
            None => {
                misses += 1;
                let held = if have_tau {
                    last_tau
                } else {
                    super::gravity_hold(&runner)
                };
                runner.apply(held, true)
            }
        };
        last_tau = row.tau;
        n += 1;
    }
    let mut fin = last_state;
    fin.seq = runner.sample_index();
    fin.flags |= state_flags::LAST;
    fin.send_ns = now_ns();
    link.send(&fin);
    PlantResult {
        metrics: m,
        samples: n,
        misses,
        late_period_starts: late,
    }
}

/// The controller's work for one state: compute → `send` → adapt, stamps as the daemon's.
#[inline]
pub fn serve(
    ctrl: &mut Controller,
    s: &StateSample,
    recv_ns: u64,
    ebp_prev_ns: &mut u32,
    send: impl FnOnce(&TorqueSample),
) {
    let t0 = now_ns();
    let out = ctrl.compute(s);
    let infer = now_ns().saturating_sub(t0);
    send(&TorqueSample {
        seq: s.seq,
        plant_id: s.plant_id,
        controller_id: 1,
        tau: out.tau,
        recv_ns,
        send_ns: now_ns(),
        infer_ns: infer.min(u32::MAX as u64) as u32,
        ebp_prev_ns: *ebp_prev_ns,
        flags: out.flags,
        version: PROTOCOL_VERSION,
    });
    let a0 = now_ns();
    let outcome = ctrl.adapt(s);
    let d = now_ns().saturating_sub(a0);
    *ebp_prev_ns = if matches!(outcome, AdaptOutcome::Skipped) {
        0
    } else {
        d.clamp(1, u32::MAX as u64) as u32
    };
}

// ---------------------------------------------------------------------------------------------
// In-process: two threads, a seqlock slot per direction, both sides spin.

/// A single-writer seqlock over `W` words (plain atomics, so no data race even when a reader
/// overlaps a write: it sees a changed version and retries).
pub struct Slot<const W: usize> {
    seq: AtomicU64,
    words: [AtomicU64; W],
}

impl<const W: usize> Slot<W> {
    pub fn new() -> Self {
        Slot {
            seq: AtomicU64::new(0),
            words: std::array::from_fn(|_| AtomicU64::new(0)),
        }
    }

    /// Only one thread may write a slot.
    #[inline]
    pub fn write(&self, v: &[u64; W]) {
        let s = self.seq.load(Ordering::Relaxed);
        self.seq.store(s + 1, Ordering::Relaxed);
        fence(Ordering::Release);
        for (w, &x) in self.words.iter().zip(v) {
            w.store(x, Ordering::Relaxed);
        }
        self.seq.store(s + 2, Ordering::Release);
    }

    /// The value, if its version is not `seen` and no write overlapped the read.
    #[inline]
    pub fn read_new(&self, seen: u64) -> Option<(u64, [u64; W])> {
        let s1 = self.seq.load(Ordering::Acquire);
        if s1 == seen || s1 & 1 == 1 {
            return None;
        }
        let mut v = [0u64; W];
        for (x, w) in v.iter_mut().zip(&self.words) {
            *x = w.load(Ordering::Relaxed);
        }
        fence(Ordering::Acquire);
        (self.seq.load(Ordering::Relaxed) == s1).then_some((s1, v))
    }
}

struct InprocPlant<'a> {
    state: &'a Slot<STATE_WORDS>,
    torque: &'a Slot<TORQUE_WORDS>,
    seen: u64,
}

impl PlantLink for InprocPlant<'_> {
    fn send(&mut self, s: &StateSample) {
        self.state.write(&state_to_words(s));
    }

    fn recv(&mut self, seq: u64, deadline: u64) -> Option<TorqueSample> {
        loop {
            if let Some((v, w)) = self.torque.read_new(self.seen) {
                self.seen = v;
                let t = torque_from_words(w);
                if t.seq == seq {
                    return (now_ns() <= deadline || t.send_ns <= deadline).then_some(t);
                }
            }
            if now_ns() >= deadline {
                return None;
            }
            core::hint::spin_loop();
        }
    }
}

/// Setup of one baseline side's thread.
#[derive(Debug, Clone, Copy)]
pub struct Rt {
    pub cpu: Option<usize>,
    pub fifo: Option<i32>,
}

/// What a side was granted.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Granted {
    pub cpu: Option<usize>,
    pub fifo: Option<i32>,
    pub detail: Vec<String>,
}

pub fn apply_rt(rt: Rt) -> Granted {
    let mut g = Granted::default();
    if let Some(c) = rt.cpu {
        match reach_ipc::rt::pin(c) {
            Ok(()) => g.cpu = Some(c),
            Err(e) => g.detail.push(format!("NOT pinned: {e}")),
        }
    }
    if let Some(p) = rt.fifo {
        match reach_ipc::rt::fifo(p) {
            Ok(()) => g.fifo = Some(p),
            Err(e) => g.detail.push(format!("NOT SCHED_FIFO: {e}")),
        }
    }
    g
}

/// The in-process baseline: plant thread on `plant`, controller thread on `ctrl_rt`.
pub fn run_inproc(
    scenario: &Scenario,
    mut ctrl: Controller,
    samples: u64,
    deadline_ns: u64,
    plant: Rt,
    ctrl_rt: Rt,
) -> (PlantResult, Granted, Granted) {
    let state = Slot::<STATE_WORDS>::new();
    let torque = Slot::<TORQUE_WORDS>::new();
    let period_ns = (1e9 / scenario.rate_hz).round() as u64;
    let spin_margin_ns = 100_000;
    let stop = AtomicBool::new(false);
    std::thread::scope(|sc| {
        let c = sc.spawn(|| {
            let g = apply_rt(ctrl_rt);
            let mut seen = 0;
            let mut ebp_prev = 0u32;
            // The plant's schedule, T_k ≈ phase + k·P (least-delayed state seen): sleep until
            // 100 µs before the next state is due, then poll. A busy-poller that never sleeps
            // would, at SCHED_FIFO, be stopped by the kernel's RT throttling (50 ms a second).
            let mut phase = u64::MAX;
            while !stop.load(Ordering::Relaxed) {
                let Some((v, w)) = state.read_new(seen) else {
                    core::hint::spin_loop();
                    continue;
                };
                let recv_ns = now_ns();
                seen = v;
                let s = state_from_words(w);
                if s.flags & state_flags::LAST != 0 {
                    break;
                }
                serve(&mut ctrl, &s, recv_ns, &mut ebp_prev, |t| {
                    torque.write(&torque_to_words(t))
                });
                phase = phase.min(s.send_ns.saturating_sub(s.seq * period_ns));
                let wake = (phase + (s.seq + 1) * period_ns).saturating_sub(spin_margin_ns);
                if wake > now_ns() {
                    reach_ipc::clock::sleep_until_ns(wake);
                }
            }
            g
        });
        let p = sc.spawn(|| {
            let g = apply_rt(plant);
            let mut link = InprocPlant {
                state: &state,
                torque: &torque,
                seen: 0,
            };
            let r = run_plant(&mut link, scenario, samples, deadline_ns, spin_margin_ns);
            (r, g)
        });
        let (r, gp) = p.join().expect("plant thread");
        stop.store(true, Ordering::Relaxed);
        let gc = c.join().expect("controller thread");
        (r, gp, gc)
    })
}

// ---------------------------------------------------------------------------------------------
// UDP on loopback: the plant here, the controller in a child process (`--udp-controller`).

struct UdpPlant {
    sock: UdpSocket,
    deadline_ns: u64,
}

impl PlantLink for UdpPlant {
    fn send(&mut self, s: &StateSample) {
        let _ = self.sock.send(&state_bytes(s));
    }

    fn recv(&mut self, seq: u64, deadline: u64) -> Option<TorqueSample> {
        let mut buf = [0u8; 128];
        loop {
            let now = now_ns();
            if now >= deadline {
                return None;
            }
            let left = deadline - now;
            // The usual case sets no timeout: it is set once to D; only after a stale datagram
            // is it shortened to what is left.
            if left < self.deadline_ns {
                let _ = self
                    .sock
                    .set_read_timeout(Some(Duration::from_nanos(left.max(1_000))));
            }
            let got = self.sock.recv(&mut buf);
            if left < self.deadline_ns {
                let _ = self
                    .sock
                    .set_read_timeout(Some(Duration::from_nanos(self.deadline_ns)));
            }
            match got {
                Ok(80) => {
                    let mut w = [0u8; 80];
                    w.copy_from_slice(&buf[..80]);
                    // SAFETY: 80 bytes into the 80-byte TorqueSample; integers and floats only.
                    let t = unsafe { core::mem::transmute::<[u8; 80], TorqueSample>(w) };
                    if t.seq == seq {
                        return (now_ns() <= deadline || t.send_ns <= deadline).then_some(t);
                    }
                }
                Ok(_) => {}
                Err(_) => return None,
            }
        }
    }
}

/// The UDP baseline: binds 127.0.0.1, starts `exe latency --udp-controller ADDR ...` (the
/// controller side), waits for its hello, then runs the plant loop on the calling thread.
#[allow(clippy::too_many_arguments)]
pub fn run_udp(
    exe: &std::path::Path,
    model: &std::path::Path,
    scenario: &Scenario,
    samples: u64,
    deadline_ns: u64,
    plant: Rt,
    ctrl_rt: Rt,
    log: &std::path::Path,
) -> Result<(PlantResult, Granted, serde_json::Value), String> {
    let sock = UdpSocket::bind("127.0.0.1:0").map_err(|e| format!("udp bind: {e}"))?;
    let addr = sock.local_addr().map_err(|e| format!("udp addr: {e}"))?;
    let mut cmd = std::process::Command::new(exe);
    cmd.arg("latency")
        .arg("--udp-controller")
        .arg(addr.to_string())
        .arg("--model")
        .arg(model);
    if let Some(c) = ctrl_rt.cpu {
        cmd.arg("--controller-cpu").arg(c.to_string());
    }
    if let Some(p) = ctrl_rt.fifo {
        cmd.arg("--fifo").arg(p.to_string());
    }
    let errf = std::fs::File::create(log).map_err(|e| format!("{}: {e}", log.display()))?;
    let child = cmd
        .stdout(std::process::Stdio::piped())
        .stderr(errf)
        .spawn()
        .map_err(|e| format!("cannot start {}: {e}", exe.display()))?;
    let mut child = super::KillOnDrop(child);
    sock.set_read_timeout(Some(Duration::from_secs(20)))
        .map_err(|e| e.to_string())?;
    let mut hello = [0u8; 16];
    let (_, peer) = sock
        .recv_from(&mut hello)
        .map_err(|e| format!("no hello from the UDP controller: {e}"))?;
    sock.connect(peer)
        .map_err(|e| format!("udp connect: {e}"))?;
    sock.set_read_timeout(Some(Duration::from_nanos(deadline_ns)))
        .map_err(|e| e.to_string())?;
    let (r, g) = std::thread::scope(|sc| {
        sc.spawn(|| {
            let g = apply_rt(plant);
            let mut link = UdpPlant { sock, deadline_ns };
            (
                run_plant(&mut link, scenario, samples, deadline_ns, 100_000),
                g,
            )
        })
        .join()
        .expect("plant thread")
    });
    let out = super::wait_child(&mut child.0, Duration::from_secs(10))?;
    let cj = out
        .lines()
        .last()
        .and_then(|l| serde_json::from_str(l).ok())
        .unwrap_or(serde_json::Value::Null);
    Ok((r, g, cj))
}

/// The UDP controller process: `reach-bench latency --udp-controller PLANT_ADDR`.
pub fn udp_controller(plant: SocketAddr, mut ctrl: Controller, rt: Rt) -> Result<(), String> {
    let sock = UdpSocket::bind("127.0.0.1:0").map_err(|e| format!("udp bind: {e}"))?;
    sock.connect(plant)
        .map_err(|e| format!("udp connect: {e}"))?;
    sock.set_read_timeout(Some(Duration::from_secs(5)))
        .map_err(|e| e.to_string())?;
    let g = apply_rt(rt);
    sock.send(b"hello").map_err(|e| format!("udp hello: {e}"))?;
    let mut buf = [0u8; 256];
    let mut ebp_prev = 0u32;
    let mut served = 0u64;
    loop {
        let n = sock.recv(&mut buf).map_err(|e| format!("udp recv: {e}"))?;
        let recv_ns = now_ns();
        if n != 224 {
            continue;
        }
        let mut w = [0u8; 224];
        w.copy_from_slice(&buf[..224]);
        // SAFETY: 224 bytes into the 224-byte StateSample; integers and floats only.
        let s = unsafe { core::mem::transmute::<[u8; 224], StateSample>(w) };
        if s.flags & state_flags::LAST != 0 {
            break;
        }
        serve(&mut ctrl, &s, recv_ns, &mut ebp_prev, |t| {
            // SAFETY: TorqueSample is 80 initialised bytes (repr(C), no padding).
            let b = unsafe { core::mem::transmute::<TorqueSample, [u8; 80]>(*t) };
            let _ = sock.send(&b);
        });
        served += 1;
    }
    let c = ctrl.counters();
    println!(
        "{}",
        serde_json::json!({"served": served, "ebp_steps": c.ebp_steps, "resets": c.resets,
                           "rt": g})
    );
    Ok(())
}
