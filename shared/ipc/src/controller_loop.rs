//! The controller's per-sample path: wait for state k, compute torque k, publish it, notify,
//! then adapt. Everything is allocated in [`ControllerLoop::new`]; [`ControllerLoop::wait`] and
//! [`ControllerLoop::serve`] allocate nothing, take no lock of ours and make no system call beyond
//! the iceoryx2 receive/loan/send/notify/wait and the vDSO clock (checked by the counting-allocator
//! test `tests/controller_alloc.rs`).

use reach_shared::control::Controller;
use reach_shared::msg::{PROTOCOL_VERSION, StateSample, Status, TorqueSample, state_flags};

use crate::clock::{now_ns, sleep_until_ns};
use crate::hist::Histogram;
use crate::transport::{ControllerPorts, HotError, HotErrors, publish, receive_newest, wait_event};
use crate::wait::WaitMode;

/// Settings of the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopConfig {
    pub wait: WaitMode,
    /// Fire the torque notifier after each send (needed unless the plant spins).
    pub notify: bool,
    /// The torque must be sent within this long after the state was published, ns; `None`: half
    /// the plant's period (the plant's default deadline).
    pub deadline_ns: Option<u64>,
    /// Hybrid: wake this long before the next state is due, ns.
    pub spin_margin_ns: u64,
}

impl Default for LoopConfig {
    fn default() -> Self {
        LoopConfig {
            wait: WaitMode::Event,
            notify: true,
            deadline_ns: None,
            spin_margin_ns: 100_000,
        }
    }
}

/// What the loop counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LoopStats {
    /// Torques sent.
    pub samples: u64,
    /// Samples that were late when received or whose torque went out past the deadline.
    pub overruns: u64,
    /// States older than one period when received.
    pub late_states: u64,
    /// Torques sent past the deadline.
    pub late_answers: u64,
    /// States never answered (seq gaps, or older states dropped for a newer one).
    pub skipped: u64,
    /// States refused for a protocol version mismatch.
    pub version_mismatch: u64,
    /// Torques that were the safe torque (state refused by validation).
    pub safe_torques: u64,
    /// Plant runs served (plant_id changes).
    pub plants: u64,
    /// Plant runs that ended with a LAST sample.
    pub runs_finished: u64,
    /// Wake-ups that found no state.
    pub empty_wakeups: u64,
    pub errors: HotErrors,
}

/// The outcome of one [`ControllerLoop::serve`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Served {
    /// No new state.
    Nothing,
    /// Torque `seq` sent; `new_plant` when this state began a new plant run.
    Torque { seq: u64, new_plant: bool },
    /// The plant marked its last sample: the run ended.
    Finished { plant_id: u64, seq: u64 },
    /// A state with another protocol version was ignored.
    Refused { version: u32 },
}

/// The controller daemon's loop state.
pub struct ControllerLoop {
    pub ports: ControllerPorts,
    pub cfg: LoopConfig,
    pub controller_id: u64,
    pub stats: LoopStats,
    plant_id: u64,
    last_seq: Option<u64>,
    last_t: f64,
    period_ns: u64,
    /// The plant's schedule: T_k ≈ phase_ns + k·period_ns (the least-delayed send_ns − k·P seen;
    /// a late state does not shift the estimate of when the next one is due).
    phase_ns: u64,
    ebp_prev_ns: u32,
    status_seq: u64,
    /// State published → received by the controller, ns.
    pub uplink: Histogram,
    /// Compute (inference) time, ns.
    pub compute: Histogram,
    /// State received → torque sent, ns.
    pub turnaround: Histogram,
    /// EBP update time, ns (adapting samples only).
    pub ebp: Histogram,
}

impl ControllerLoop {
    pub fn new(ports: ControllerPorts, cfg: LoopConfig, controller_id: u64) -> Self {
        ControllerLoop {
            ports,
            cfg,
            controller_id,
            stats: LoopStats::default(),
            plant_id: 0,
            last_seq: None,
            last_t: 0.0,
            period_ns: 0,
            phase_ns: 0,
            ebp_prev_ns: 0,
            status_seq: 0,
            uplink: Histogram::new(),
            compute: Histogram::new(),
            turnaround: Histogram::new(),
            ebp: Histogram::new(),
        }
    }

    /// The plant's period as learned from its samples, ns (0 before two samples).
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    pub fn plant_id(&self) -> u64 {
        self.plant_id
    }

    /// Waits until a state may be available or `timeout_ns` passed.
    #[inline]
    pub fn wait(&mut self, timeout_ns: u64) -> Result<(), HotError> {
        let start = now_ns();
        let end = start.saturating_add(timeout_ns);
        match self.cfg.wait {
            WaitMode::Event => wait_event(&self.ports.state_listener, timeout_ns).map(|_| ()),
            WaitMode::Spin => {
                self.spin_until(end, false)?;
                Ok(())
            }
            WaitMode::Hybrid => {
                if self.period_ns > 0 && self.phase_ns > 0 {
                    let next = self.last_seq.map_or(0, |s| s + 1);
                    let due = self.phase_ns + next * self.period_ns;
                    let wake = due.saturating_sub(self.cfg.spin_margin_ns);
                    if wake > start && wake < end {
                        sleep_until_ns(wake);
                    }
                    // Poll until half a period past the due time, then fall back to the event.
                    let poll_end = (due + self.period_ns / 2).min(end);
                    if self.spin_until(poll_end, true)? {
                        return Ok(());
                    }
                }
                let now = now_ns();
                if now >= end {
                    return Ok(());
                }
                wait_event(&self.ports.state_listener, end - now).map(|_| ())
            }
        }
    }

    /// Polls the state subscriber until a sample is there (true) or `end_ns` (false). With
    /// `yield_cpu` each poll is followed by `sched_yield` (hybrid: if the plant shares this CPU,
    /// polling must not keep it from publishing; on a CPU of its own the yield returns at once).
    #[inline]
    fn spin_until(&self, end_ns: u64, yield_cpu: bool) -> Result<bool, HotError> {
        loop {
            if self
                .ports
                .state
                .has_samples()
                .map_err(|_| HotError::Receive)?
            {
                return Ok(true);
            }
            if now_ns() >= end_ns || crate::signal::stop_requested() {
                return Ok(false);
            }
            if yield_cpu {
                std::thread::yield_now();
            } else {
                core::hint::spin_loop();
            }
        }
    }

    /// Takes the newest state, if any, and answers it: compute → loan/send torque → notify →
    /// adapt (SPEC §6: adaptation stays off the latency path).
    #[inline]
    pub fn serve(&mut self, ctrl: &mut Controller) -> Result<Served, HotError> {
        let (s, skipped) = match receive_newest(&self.ports.state) {
            Ok(v) => v,
            Err(e) => {
                self.stats.errors.count(e);
                return Err(e);
            }
        };
        let recv_ns = now_ns();
        self.stats.skipped += skipped;
        let Some(s) = s else {
            self.stats.empty_wakeups += 1;
            return Ok(Served::Nothing);
        };
        Ok(self.answer(ctrl, &s, recv_ns))
    }

    #[inline]
    fn answer(&mut self, ctrl: &mut Controller, s: &StateSample, recv_ns: u64) -> Served {
        if s.version != PROTOCOL_VERSION {
            self.stats.version_mismatch += 1;
            return Served::Refused { version: s.version };
        }
        let new_plant = s.plant_id != self.plant_id;
        if new_plant {
            ctrl.restart();
            self.plant_id = s.plant_id;
            self.last_seq = None;
            self.period_ns = 0;
            self.phase_ns = 0;
            self.ebp_prev_ns = 0;
            self.stats.plants += 1;
        }
        if s.flags & state_flags::LAST != 0 {
            self.stats.runs_finished += 1;
            self.last_seq = Some(s.seq);
            return Served::Finished {
                plant_id: s.plant_id,
                seq: s.seq,
            };
        }
        if let Some(prev) = self.last_seq {
            if s.seq > prev + 1 {
                self.stats.skipped += s.seq - prev - 1;
            }
            if s.seq > prev && self.period_ns == 0 {
                let dt = (s.t - self.last_t) / (s.seq - prev) as f64;
                if dt.is_finite() && dt > 0.0 {
                    self.period_ns = (dt * 1e9).round() as u64;
                }
            }
        }
        self.last_seq = Some(s.seq);
        self.last_t = s.t;
        if self.period_ns > 0 && s.send_ns > 0 {
            let phase = s.send_ns.saturating_sub(s.seq * self.period_ns);
            if self.phase_ns == 0 || phase < self.phase_ns {
                self.phase_ns = phase;
            }
        }

        let t0 = now_ns();
        let out = ctrl.compute(s);
        let t1 = now_ns();
        let infer_ns = t1.saturating_sub(t0);
        if out.flags & reach_shared::msg::torque_flags::SAFE_TORQUE != 0 {
            self.stats.safe_torques += 1;
        }
        let sent = match self.ports.torque.loan_uninit() {
            Ok(slot) => {
                let send_ns = now_ns();
                let slot = slot.write_payload(TorqueSample {
                    seq: s.seq,
                    plant_id: s.plant_id,
                    controller_id: self.controller_id,
                    tau: out.tau,
                    recv_ns,
                    send_ns,
                    infer_ns: infer_ns.min(u32::MAX as u64) as u32,
                    ebp_prev_ns: self.ebp_prev_ns,
                    flags: out.flags,
                    version: PROTOCOL_VERSION,
                });
                match slot.send() {
                    Ok(_) => Some(send_ns),
                    Err(_) => {
                        self.stats.errors.count(HotError::Send);
                        None
                    }
                }
            }
            Err(_) => {
                self.stats.errors.count(HotError::Loan);
                None
            }
        };
        if sent.is_some() && self.cfg.notify && self.ports.torque_notifier.notify().is_err() {
            self.stats.errors.count(HotError::Notify);
        }
        // Adaptation after the torque is out (off the latency path).
        let a0 = now_ns();
        let outcome = ctrl.adapt(s);
        let a1 = now_ns();
        self.ebp_prev_ns = if matches!(outcome, reach_shared::control::AdaptOutcome::Skipped) {
            0
        } else {
            let d = a1.saturating_sub(a0);
            self.ebp.record(d);
            d.min(u32::MAX as u64) as u32
        };

        // Measurements and overruns.
        self.compute.record(infer_ns);
        let uplink = recv_ns.saturating_sub(s.send_ns);
        if s.send_ns > 0 {
            self.uplink.record(uplink);
        }
        if let Some(send_ns) = sent {
            self.stats.samples += 1;
            self.turnaround.record(send_ns.saturating_sub(recv_ns));
            let deadline = self.cfg.deadline_ns.unwrap_or(self.period_ns / 2);
            let late_state = self.period_ns > 0 && s.send_ns > 0 && uplink > self.period_ns;
            let late_answer =
                deadline > 0 && s.send_ns > 0 && send_ns.saturating_sub(s.send_ns) > deadline;
            self.stats.late_states += late_state as u64;
            self.stats.late_answers += late_answer as u64;
            self.stats.overruns += (late_state || late_answer) as u64;
        }
        Served::Torque {
            seq: s.seq,
            new_plant,
        }
    }

    /// Publishes a heartbeat (call about every 100 ms, off the sample path).
    pub fn heartbeat(&mut self, ctrl: &Controller) {
        self.status_seq += 1;
        let st = Status {
            id: self.controller_id,
            time_ns: now_ns(),
            samples: self.stats.samples,
            misses: self.stats.overruns,
            rejected: ctrl.counters().rejected,
            role: 1,
            version: PROTOCOL_VERSION,
        };
        if let Err(e) = publish(&self.ports.status, st) {
            self.stats.errors.count(e);
        }
    }
}
