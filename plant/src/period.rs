//! The plant's real-time loop: set-up, one period after the other on absolute deadlines, and the
//! summary at the end.
//!
//! Timing of period k (T_k = T_0 + k·P, P = 1/rate_hz):
//!
//! ```text
//!  T_k                      T_k + D                          T_k+1
//!   |-- observe, publish k --|-- (torque k must be here) ----|
//!   |   wait for torque k    |  integrate [t_k, t_k+1] with   |
//!   |                        |  torque k, or the held one     |
//! ```
//!
//! The torque deadline D is `--deadline-us` after the state was published (default P/2). As soon
//! as torque k arrives the period is integrated and logged; the loop then sleeps until T_k+1.

use std::sync::atomic::{AtomicBool, Ordering};

use heapless::spsc::Queue;
use reach_ipc::clock::{now_ns, sleep_then_spin_until_ns, sleep_until_ns, spin_until_ns};
use reach_ipc::hist::Histogram;
use reach_ipc::iceoryx2::port::update_connections::UpdateConnections;
use reach_ipc::rt::{self, RtRequest};
use reach_ipc::signal;
use reach_ipc::transport::{
    self, HotError, HotErrors, PlantPorts, Services, SetupError, publish, receive_newest,
    wait_event,
};
use reach_ipc::wait::WaitMode;
use reach_shared::log::LogRow;
use reach_shared::msg::{
    PROTOCOL_VERSION, StateSample, Status, TorqueSample, state_flags, torque_flags,
};
use reach_shared::runner::{PlantOptions, Runner};
use reach_shared::scenario::Scenario;

use crate::Args;
use crate::writer::{self, QUEUE_CAPACITY};
use reach_ipc::loop_hist::LoopHistograms as Hdr;
use reach_shared::hold::{Brake, HoldCounts, HoldEvent, SafeHold, StopCause, StopLimits};

/// Why the loop stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stop {
    EndOfScenario,
    Signal,
}

/// Protective stops whose move the loop records (a fixed capacity: the loop allocates nothing).
/// A stop lasts until the arm rests, at least a few hundred ms, so this is hours of a controller
/// that loses the arm all the time; the hour soak's stops number a few.
pub const STOP_RECORD: usize = 4096;

/// Counters of the real-time loop.
#[derive(Debug, Clone, Copy, Default)]
pub struct Counts {
    pub samples: u64,
    /// Misses, safe holds and protective stops, as counted by the shared miss policy.
    pub hold: HoldCounts,
    /// Torques that came too late (for an earlier sample, or sent after the deadline), discarded.
    pub stale_torques: u64,
    /// Torques with a foreign plant_id or protocol version, or a NaN/Inf value, discarded.
    pub foreign_torques: u64,
    /// Torques flagged SAFE_TORQUE (the controller refused the state), not applied: a miss.
    pub safe_torques: u64,
    /// Log rows dropped because the writer queue was full.
    pub dropped_rows: u64,
    /// Periods that started late by more than one period (the loop fell behind).
    pub overruns: u64,
    /// The sample of the first miss, if any: log rows before it are exactly the in-process
    /// simulation's (the e2e tests compare that much of a run with misses).
    pub first_miss: Option<u64>,
    pub errors: HotErrors,
    /// Protective stops past [`STOP_RECORD`]: counted, but their moves are not marked lost.
    pub stops_unrecorded: u64,
    /// This run's id on the wire: the runner's (from --seed) mixed with the start time and pid,
    /// so that a restarted plant with the same seed is a new plant to the controller.
    pub plant_id: u64,
}

struct Timing {
    /// State published → torque received.
    round_trip: Histogram,
    /// State published → received by the controller (controller's stamp).
    uplink: Histogram,
    /// Torque sent by the controller → received by the plant.
    downlink: Histogram,
    /// Controller inference time (from the torque sample).
    infer: Histogram,
    /// Lateness of the period start (wake-up − T_k).
    wake: Histogram,
}

fn opts(a: &Args) -> PlantOptions {
    PlantOptions {
        acc_noise: a.sensor_noise,
        seed: a.seed,
        ..PlantOptions::default()
    }
}

fn setup_err(e: SetupError) -> (u8, String) {
    match e {
        SetupError::Busy(m) => (3, m),
        SetupError::Prefix(m) | SetupError::Config(m) => (2, m),
        SetupError::Iceoryx(m) => (1, m),
    }
}

/// Runs the plant; `Err((exit code, message))` on failure.
pub fn run(a: &Args) -> Result<(), (u8, String)> {
    let scenario = Scenario::load(&a.scenario).map_err(|e| (2, format!("{e}")))?;
    if !a.sensor_noise.is_finite() || a.sensor_noise < 0.0 {
        return Err((
            2,
            format!(
                "--sensor-noise {} must be a finite number >= 0",
                a.sensor_noise
            ),
        ));
    }
    if !(a.brake_kp.is_finite() && a.brake_kp >= 0.0 && a.brake_kd.is_finite() && a.brake_kd >= 0.0)
    {
        return Err((
            2,
            "--brake-kp and --brake-kd must be finite and >= 0".into(),
        ));
    }
    if !(a.speed_limit.is_finite() && a.speed_limit > 0.0) {
        return Err((
            2,
            "--speed-limit must be a finite number of rad/s above 0".into(),
        ));
    }
    if !(a.track_limit.is_finite() && a.track_limit >= 0.0) {
        return Err((
            2,
            "--track-limit must be a finite number of metres, >= 0 (0 turns the track monitor off)"
                .into(),
        ));
    }
    if !(a.wait_for_controller.is_finite() && a.wait_for_controller >= 0.0) {
        return Err((2, "--wait-for-controller must be >= 0 seconds".into()));
    }
    let period_ns = (1e9 / scenario.rate_hz).round() as u64;
    let deadline_ns = a.deadline_us.map_or(period_ns / 2, |us| us * 1000);
    if deadline_ns == 0 || deadline_ns >= period_ns {
        return Err((
            2,
            format!(
                "--deadline-us {} must be > 0 and below the period ({} µs)",
                deadline_ns / 1000,
                period_ns / 1000
            ),
        ));
    }
    let log = reach_shared::log::create(&a.log)
        .map_err(|e| (2, format!("cannot create log {}: {e}", a.log.display())))?;

    signal::install().map_err(|e| (1, format!("cannot install signal handlers: {e}")))?;
    let cfg = transport::config(&a.service_prefix, a.iox_config.as_deref()).map_err(setup_err)?;
    let (node, _cleanup) = transport::open_node("reach-plant", &cfg).map_err(setup_err)?;
    let names = transport::Names::new(&a.service_prefix).map_err(setup_err)?;
    let services = Services::open(&node, names).map_err(setup_err)?;
    let ports = PlantPorts::open(&services).map_err(setup_err)?;

    let runner = Runner::new(scenario.clone(), opts(a));
    // SAFETY: getpid has no preconditions.
    let pid = unsafe { libc::getpid() } as u64;
    let plant_id = (runner.plant_id() ^ now_ns().rotate_left(17) ^ (pid << 40)) | 1;
    tracing::info!(
        "reach-plant: scenario {} ({} moves, {} Hz, adapt {}), period {} µs, torque deadline {} µs \
         after publish, wait {}, services {}/*, plant id {:#018x}",
        a.scenario.display(),
        scenario.moves.len(),
        scenario.rate_hz,
        scenario.adapt,
        period_ns / 1000,
        deadline_ns / 1000,
        a.wait,
        a.service_prefix,
        plant_id
    );

    if a.wait_for_controller > 0.0 {
        let until = now_ns() + (a.wait_for_controller * 1e9) as u64;
        let mut attached = services.controller_attached();
        while !attached && now_ns() < until && !signal::stop_requested() {
            std::thread::sleep(std::time::Duration::from_millis(10));
            attached = services.controller_attached();
        }
        if attached {
            tracing::info!("controller attached; starting");
        } else if !signal::stop_requested() {
            tracing::warn!(
                "no controller attached after {} s; starting anyway (expect misses and the safe hold)",
                a.wait_for_controller
            );
        }
    }
    // Connect to the subscribers now, so that the first state is not lost to a lazy connect.
    if let Err(e) = ports.state.update_connections() {
        tracing::warn!("state publisher: update_connections: {e:?}");
    }

    // The log queue and the writer thread. The writer is spawned before the RT set-up, so it
    // keeps the default affinity and scheduling.
    let mut queue: Box<Queue<LogRow, QUEUE_CAPACITY>> = Box::new(Queue::new());
    let (prod, cons) = queue.split();
    let done = AtomicBool::new(false);
    let result = std::thread::scope(|scope| {
        let writer = std::thread::Builder::new()
            .name("log-writer".into())
            .spawn_scoped(scope, || writer::run(cons, log, &done))
            .map_err(|e| (1, format!("cannot start the log writer: {e}")))?;
        let granted = rt::apply(
            "reach-plant",
            RtRequest {
                cpu: a.cpu,
                fifo: a.fifo,
                mlock: a.mlock,
            },
        );
        let mut lp = Loop {
            a,
            ports: &ports,
            services: &services,
            runner,
            prod,
            period_ns,
            deadline_ns,
            brake: Brake {
                kp: a.brake_kp,
                kd: a.brake_kd,
            },
            c: Counts {
                plant_id,
                ..Counts::default()
            },
            hdr: a.hist_dir.as_ref().map(|_| Box::new(Hdr::new(period_ns))),
            stops: Box::new(heapless::Vec::new()),
            t: Timing {
                round_trip: Histogram::new(),
                uplink: Histogram::new(),
                downlink: Histogram::new(),
                infer: Histogram::new(),
                wake: Histogram::new(),
            },
        };
        let started = now_ns();
        let stop = lp.run();
        let wall_s = (now_ns() - started) as f64 / 1e9;
        done.store(true, Ordering::Release);
        let report = writer
            .join()
            .map_err(|_| (1, "the log writer panicked".to_string()))?;
        if let (Some(dir), Some(h)) = (&a.hist_dir, &lp.hdr) {
            h.write(dir).map_err(|e| (1, e))?;
        }
        Ok::<_, (u8, String)>((
            stop, lp.c, lp.t, report, granted, wall_s, lp.runner, lp.stops,
        ))
    });
    let (stop, c, t, mut report, granted, wall_s, runner, stops) = result?;
    reach_shared::runner::mark_stops(&mut report.moves, &stops);
    summarise(
        a, &scenario, stop, &c, &t, &report, &granted, wall_s, &runner,
    )?;
    drop(ports);
    drop(services);
    drop(node);
    transport::release_domain(&cfg);
    Ok(())
}

struct Loop<'a, 'q> {
    a: &'a Args,
    ports: &'a PlantPorts,
    services: &'a Services,
    runner: Runner,
    prod: heapless::spsc::Producer<'q, LogRow>,
    period_ns: u64,
    deadline_ns: u64,
    brake: Brake,
    c: Counts,
    /// Per-sample HDR histograms (`--hist-dir`).
    hdr: Option<Box<Hdr>>,
    /// The protective stops so far: (move, cause), for the per-move summary.
    stops: Box<heapless::Vec<(u32, StopCause), STOP_RECORD>>,
    t: Timing,
}

impl Loop<'_, '_> {
    /// Waits until `t` per the wait mode.
    #[inline]
    fn wait_until(&self, t: u64) {
        match self.a.wait {
            WaitMode::Spin => spin_until_ns(t),
            WaitMode::Hybrid | WaitMode::Event => {
                sleep_then_spin_until_ns(t, self.a.spin_margin_us * 1000)
            }
        }
    }

    /// Waits for torque `seq` until `deadline`; `None` on a miss.
    #[inline]
    fn wait_torque(&mut self, seq: u64, plant_id: u64, deadline: u64) -> Option<TorqueSample> {
        let spin_end = match self.a.wait {
            WaitMode::Spin => u64::MAX,
            WaitMode::Hybrid => now_ns() + self.a.spin_budget_us * 1000,
            WaitMode::Event => 0,
        };
        loop {
            match receive_newest(&self.ports.torque) {
                Ok((Some(t), _older)) => {
                    if t.plant_id != plant_id
                        || t.version != PROTOCOL_VERSION
                        || !t.tau.iter().all(|x| x.is_finite())
                    {
                        // A NaN/Inf torque would poison the physics: refused like a foreign one
                        // (the period counts as a miss).
                        self.c.foreign_torques += 1;
                    } else if t.seq == seq && t.flags & torque_flags::SAFE_TORQUE != 0 {
                        // The controller refused state k (NaN, Inf or absurd) and sent only its
                        // safe torque (gravity compensation): the plant's own hold and brake take
                        // over, as if it had not answered. Applying it as a normal torque lets an
                        // arm the controller no longer understands spin up without bound.
                        self.c.safe_torques += 1;
                        return None;
                    } else if t.seq == seq {
                        // Found after the deadline only because the plant itself was late to
                        // look (preempted): on time if the controller sent it in time.
                        if now_ns() <= deadline || t.send_ns <= deadline {
                            return Some(t);
                        }
                        self.c.stale_torques += 1;
                        return None;
                    } else if t.seq < seq {
                        self.c.stale_torques += 1;
                    }
                }
                Ok((None, _)) => {}
                Err(e) => self.c.errors.count(e),
            }
            let now = now_ns();
            if now >= deadline {
                return None;
            }
            if now < spin_end {
                if self.a.wait == WaitMode::Hybrid {
                    // Let a controller sharing this CPU run (returns at once on a CPU of its own).
                    std::thread::yield_now();
                } else {
                    core::hint::spin_loop();
                }
                continue;
            }
            if let Err(e) = wait_event(&self.ports.torque_listener, deadline - now) {
                self.c.errors.count(e);
                // Do not busy-loop on a broken listener: sleep to the deadline, check once more.
                sleep_until_ns(deadline);
            }
        }
    }

    fn heartbeat(&mut self) {
        let st = Status {
            id: self.c.plant_id,
            time_ns: now_ns(),
            samples: self.c.samples,
            misses: self.c.hold.misses,
            rejected: 0,
            role: 0,
            version: PROTOCOL_VERSION,
        };
        if let Err(e) = publish(&self.ports.status, st) {
            self.c.errors.count(e);
        }
    }

    fn publish_state(&mut self, s: &mut StateSample) -> Result<(), HotError> {
        s.send_ns = now_ns();
        publish(&self.ports.state, *s)?;
        if !self.a.no_notify {
            self.ports
                .state_notifier
                .notify()
                .map_err(|_| HotError::Notify)?;
        }
        Ok(())
    }

    /// The periods; nothing in here allocates or does I/O (rows go to the writer queue; the few
    /// log lines are on state changes of the safe hold, at most a few per second by construction
    /// of the hold hysteresis).
    fn run(&mut self) -> Stop {
        let p = self.period_ns;
        let hb_every = (100_000_000 / p).max(1);
        let t0 = now_ns() + p;
        let mut hold = SafeHold::new(
            self.brake,
            self.a.hold_after,
            StopLimits {
                speed_limit: self.a.speed_limit,
                track_limit: self.a.track_limit,
                ..StopLimits::default_at(1.0 / self.runner.dt())
            },
            self.runner.state(),
            self.runner.payload(),
        );
        let mut last_state = StateSample::ZERO;
        let stop = loop {
            let k = self.runner.sample_index();
            let tk = t0 + k * p;
            self.wait_until(tk);
            if signal::stop_requested() {
                break Stop::Signal;
            }
            let woke = now_ns();
            self.t.wake.record(woke.saturating_sub(tk));
            if let Some(h) = &mut self.hdr {
                h.wake(tk, woke);
            }
            if woke > tk + p {
                self.c.overruns += 1;
            }
            let Some(mut s) = self.runner.observe() else {
                break Stop::EndOfScenario;
            };
            s.plant_id = self.c.plant_id;
            let ev = hold.monitor(&s);
            if let HoldEvent::StopEntered(cause) = ev
                && self.stops.push((s.move_index, cause)).is_err()
            {
                self.c.stops_unrecorded += 1;
            }
            match ev {
                HoldEvent::StopEntered(StopCause::Speed) => tracing::warn!(
                    "a joint passed {} rad/s at sample {k}: protective stop (the controller lost \
                     the arm; braking until it rests)",
                    self.a.speed_limit
                ),
                HoldEvent::StopEntered(StopCause::Track) => tracing::warn!(
                    "the tip is more than {} m off move {}'s line at sample {k}: protective stop \
                     (the controller lost the arm; braking until it rests)",
                    self.a.track_limit,
                    s.move_index
                ),
                HoldEvent::StopReleased => {
                    tracing::warn!("arm at rest at sample {k}: protective stop released")
                }
                _ => {}
            }
            s.flags |= hold.state_flags();
            if let Err(e) = self.publish_state(&mut s) {
                self.c.errors.count(e);
            }
            last_state = s;
            let got = self.wait_torque(s.seq, s.plant_id, s.send_ns + self.deadline_ns);
            let answer = got.map(|t| {
                let now = now_ns();
                self.t.round_trip.record(now.saturating_sub(s.send_ns));
                self.t.uplink.record(t.recv_ns.saturating_sub(s.send_ns));
                self.t.downlink.record(now.saturating_sub(t.send_ns));
                self.t.infer.record(t.infer_ns as u64);
                if let Some(h) = &mut self.hdr {
                    h.answered(s.send_ns, now, &t);
                }
                hold.answer_flags(t.flags);
                t.tau
            });
            let (tau, missed, ev) = hold.torque(answer, self.runner.state(), self.runner.payload());
            match ev {
                HoldEvent::None | HoldEvent::StopEntered(_) | HoldEvent::StopReleased => {}
                HoldEvent::Entered { silent } => tracing::warn!(
                    "controller silent for {silent} periods at sample {k}: safe hold \
                     (joint brake around the current position + gravity)"
                ),
                HoldEvent::Released => {
                    tracing::warn!("controller answers again at sample {k}: safe hold released")
                }
            }
            self.c.hold = hold.counts;
            if missed && self.c.first_miss.is_none() {
                self.c.first_miss = Some(k);
            }
            let row = self.runner.apply(tau, missed);
            hold.applied(row.tau);
            self.c.samples += 1;
            if self.prod.enqueue(row).is_err() {
                self.c.dropped_rows += 1;
            }
            if self.c.samples.is_multiple_of(hb_every) {
                self.heartbeat();
            }
        };
        // Tell the controller the run is over: a last state marked LAST (not to be answered).
        let mut fin = last_state;
        fin.seq = self.runner.sample_index();
        fin.flags |= state_flags::LAST;
        if let Err(e) = self.publish_state(&mut fin) {
            self.c.errors.count(e);
        }
        self.heartbeat();
        let _ = self.services;
        stop
    }
}

#[allow(clippy::too_many_arguments)]
fn summarise(
    a: &Args,
    scenario: &Scenario,
    stop: Stop,
    c: &Counts,
    t: &Timing,
    report: &writer::WriterReport,
    granted: &rt::RtGranted,
    wall_s: f64,
    runner: &Runner,
) -> Result<(), (u8, String)> {
    let stop_s = match stop {
        Stop::EndOfScenario => "end of scenario".to_string(),
        Stop::Signal => signal::signal_name(signal::signal_number()).to_string(),
    };
    let rt = t.round_trip.percentiles();
    tracing::info!(
        "reach-plant summary: stopped by {stop_s}; {} samples ({:.3} s plant time, {:.3} s wall), \
         {} misses (max {} in a row), {} safe hold(s) over {} periods, {} protective stop(s) \
         ({} off track) over {} periods, {} stale and {} foreign \
         torques, {} late period starts, {} log rows written, {} dropped, {} transport errors",
        c.samples,
        runner.sample_index() as f64 / scenario.rate_hz,
        wall_s,
        c.hold.misses,
        c.hold.max_consecutive_misses,
        c.hold.holds,
        c.hold.hold_periods,
        c.hold.protective_stops,
        c.hold.track_stops,
        c.hold.stop_periods,
        c.stale_torques,
        c.foreign_torques,
        c.overruns,
        report.rows,
        c.dropped_rows,
        c.errors.total()
    );
    tracing::info!("round trip {rt}; wake-up lateness {}", t.wake.percentiles());
    if c.dropped_rows > 0 {
        tracing::error!(
            "{} log rows were dropped (writer queue full): the log is incomplete",
            c.dropped_rows
        );
    }
    for m in &report.moves {
        tracing::info!(
            "move {}: C {} payload {} kg, distance {:.1} mm, rise {:.3} s, final error {:.3} mm, \
             overshoot {:.3} mm, {:.3} s{}",
            m.index,
            m.damping,
            m.payload,
            m.distance * 1e3,
            m.rise_s,
            m.final_error * 1e3,
            m.overshoot * 1e3,
            m.duration_s,
            match m.stopped_by() {
                None => "",
                Some(StopCause::Speed) => "; lost (protective stop: joint speed)",
                Some(StopCause::Track) => "; lost (protective stop: off track)",
            }
        );
    }
    if c.stops_unrecorded > 0 {
        tracing::warn!(
            "{} protective stops past the first {STOP_RECORD}: their moves are not marked lost",
            c.stops_unrecorded
        );
    }
    if let Some(path) = &a.summary {
        let pj = |h: &Histogram| -> serde_json::Value {
            serde_json::from_str(&h.percentiles().to_json()).expect("valid JSON")
        };
        let v = serde_json::json!({
            "role": "plant",
            "scenario": a.scenario.display().to_string(),
            "log": a.log.display().to_string(),
            "stopped_by": stop_s,
            "rate_hz": scenario.rate_hz,
            "deadline_us": a.deadline_us,
            "wait": a.wait.name(),
            "samples": c.samples,
            "plant_time_s": runner.sample_index() as f64 / scenario.rate_hz,
            "wall_s": wall_s,
            "misses": c.hold.misses,
            "max_consecutive_misses": c.hold.max_consecutive_misses,
            "first_miss_sample": c.first_miss,
            "safe_holds": c.hold.holds,
            "safe_hold_periods": c.hold.hold_periods,
            "protective_stops": c.hold.protective_stops,
            "protective_stop_periods": c.hold.stop_periods,
            "track_stops": c.hold.track_stops,
            "stops_unrecorded": c.stops_unrecorded,
            "track_limit_m": a.track_limit,
            "stale_torques": c.stale_torques,
            "foreign_torques": c.foreign_torques,
            "safe_torques": c.safe_torques,
            "late_period_starts": c.overruns,
            "log_rows": report.rows,
            "dropped_rows": c.dropped_rows,
            "transport_errors": {
                "loan": c.errors.loan, "send": c.errors.send, "receive": c.errors.receive,
                "notify": c.errors.notify, "wait": c.errors.wait,
            },
            "rt": {"cpu": granted.cpu, "fifo": granted.fifo, "mlock": granted.mlock,
                   "detail": granted.lines},
            "plant_id": format!("{:#018x}", c.plant_id),
            "timing": {
                "round_trip": pj(&t.round_trip),
                "uplink": pj(&t.uplink),
                "downlink": pj(&t.downlink),
                "controller_infer": pj(&t.infer),
                "wake_lateness": pj(&t.wake),
            },
            "moves": report.moves,
        });
        let text = serde_json::to_string_pretty(&v).expect("plain data");
        std::fs::write(path, text + "\n")
            .map_err(|e| (1, format!("cannot write summary {}: {e}", path.display())))?;
    }
    if let Some(e) = &report.error {
        return Err((1, e.clone()));
    }
    Ok(())
}
