//! What the soak watches while the daemons run: the plant's trajectory log (tailed), the RSS of
//! both processes (/proc/PID/status), and the status heartbeats both publish on `P/status`.

use std::collections::VecDeque;
use std::fs::File;
use std::io::Read;
use std::path::Path;

use reach_ipc::iceoryx2::port::subscriber::Subscriber;
use reach_ipc::iceoryx2::prelude::*;
use reach_ipc::transport::{self, Services, Svc};
use reach_shared::log::{self, LogRow};
use reach_shared::msg::Status;

/// Resident set size of a process, KiB (`VmRSS` of /proc/PID/status).
pub fn rss_kib(pid: u32) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = text.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// The CPU time the hypervisor gave to others while this machine's CPUs wanted to run (the
/// `steal` column of `/proc/stat`'s `cpu` line, summed over every CPU), in clock ticks: a VM's
/// stall shows here, and a soak's deadline misses in a cycle with a large steal are the host's,
/// not the daemons'.
pub fn parse_cpu_steal_ticks(stat: &str) -> Option<u64> {
    let line = stat.lines().find(|l| l.starts_with("cpu "))?;
    // cpu user nice system idle iowait irq softirq steal ...
    line.split_whitespace().nth(8)?.parse().ok()
}

/// The machine's stolen CPU time ([`parse_cpu_steal_ticks`]) since the soak began and since
/// the last cycle, in ms; every reading is `None` where `/proc/stat` has no steal column (not
/// Linux, or a kernel without it).
pub struct StealClock {
    ms_per_tick: u64,
    start: Option<u64>,
    // A Cell so that the soak's cycle closure and the run's end can both read the clock.
    last: std::cell::Cell<Option<u64>>,
}

impl StealClock {
    pub fn start() -> Self {
        // SAFETY: sysconf only reads a configuration value; it has no memory-safety preconditions.
        let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
        let hz = if hz > 0 { hz as u64 } else { 100 };
        let mut c = StealClock {
            ms_per_tick: 1000 / hz.min(1000),
            start: None,
            last: std::cell::Cell::new(None),
        };
        c.start = c.now();
        c.last.set(c.start);
        c
    }

    fn now(&self) -> Option<u64> {
        let text = std::fs::read_to_string("/proc/stat").ok()?;
        Some(parse_cpu_steal_ticks(&text)? * self.ms_per_tick)
    }

    /// Stolen since the last lap (or the start).
    pub fn lap(&self) -> Option<u64> {
        let now = self.now();
        let since = now.zip(self.last.get()).map(|(n, l)| n.saturating_sub(l));
        self.last.set(now);
        since
    }

    /// Stolen since the start.
    pub fn total(&self) -> Option<u64> {
        self.now().zip(self.start).map(|(n, s)| n.saturating_sub(s))
    }
}

/// Reads the plant's CSV log as it grows and checks that row k holds t = k / rate_hz.
pub struct LogTail {
    file: File,
    buf: Vec<u8>,
    header_seen: bool,
    rate_hz: f64,
    /// Rows read.
    pub rows: u64,
    /// Rows whose t is not the next k / rate_hz: missing rows before them (a gap), counted.
    pub gaps: u64,
    /// Rows whose t did not increase.
    pub out_of_order: u64,
    /// Lines that did not parse (or a wrong header).
    pub malformed: u64,
    /// Rows with a non-finite number.
    pub non_finite: u64,
}

impl LogTail {
    pub fn open(path: &Path, rate_hz: f64) -> std::io::Result<Self> {
        Ok(LogTail {
            file: File::open(path)?,
            buf: Vec::with_capacity(1 << 20),
            header_seen: false,
            rate_hz,
            rows: 0,
            gaps: 0,
            out_of_order: 0,
            malformed: 0,
            non_finite: 0,
        })
    }

    /// Reads what was appended and hands each complete row to `f`.
    pub fn poll(&mut self, mut f: impl FnMut(&LogRow)) -> std::io::Result<()> {
        self.file.read_to_end(&mut self.buf)?;
        let Some(last_nl) = self.buf.iter().rposition(|&b| b == b'\n') else {
            return Ok(());
        };
        let mut start = 0;
        for i in 0..=last_nl {
            if self.buf[i] != b'\n' {
                continue;
            }
            let line = &self.buf[start..i];
            start = i + 1;
            let Ok(line) = std::str::from_utf8(line) else {
                self.malformed += 1;
                continue;
            };
            if !self.header_seen {
                self.header_seen = true;
                if line.trim_end() != log::HEADER {
                    self.malformed += 1;
                }
                continue;
            }
            match log::parse_row(line) {
                Ok(row) => {
                    self.check(&row);
                    f(&row);
                }
                Err(_) => self.malformed += 1,
            }
        }
        self.buf.drain(..=last_nl);
        Ok(())
    }

    fn check(&mut self, row: &LogRow) {
        let expected = self.rows as f64 / self.rate_hz;
        if row.t != expected {
            // Which sample is it? t = k / rate exactly, so k is recoverable.
            let k = (row.t * self.rate_hz).round();
            if k > self.rows as f64 {
                self.gaps += k as u64 - self.rows;
                self.rows = k as u64;
            } else {
                self.out_of_order += 1;
            }
        }
        let finite = row
            .q
            .iter()
            .chain(&row.qd)
            .chain(&row.tau)
            .chain(&row.tip)
            .chain(&row.tip_vel)
            .all(|x| x.is_finite());
        if !finite {
            self.non_finite += 1;
        }
        self.rows += 1;
    }
}

/// The latest heartbeats of the plant and the controller, with a short history of the plant's
/// (to attribute misses to the sample at which a cycle ended).
pub struct Heartbeats {
    // Dropped in this order: port, services, node.
    sub: Subscriber<Svc, Status, ()>,
    _services: Services,
    _node: Node<Svc>,
    pub cfg: Config,
    /// (samples, misses) of the plant, oldest first, about 100 ms apart, last ~30 s.
    plant: VecDeque<(u64, u64)>,
    /// (samples, overruns, rejected) of the controller.
    ctrl: VecDeque<(u64, u64, u64)>,
}

impl Heartbeats {
    pub fn open(prefix: &str) -> Result<Self, String> {
        let cfg = transport::config(prefix, None).map_err(|e| e.to_string())?;
        let node = NodeBuilder::new()
            .name(&NodeName::new("reach-bench-soak").map_err(|e| format!("{e:?}"))?)
            .config(&cfg)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| format!("iceoryx2 node: {e:?}"))?;
        let names = transport::Names::new(prefix).map_err(|e| e.to_string())?;
        let services = Services::open(&node, names).map_err(|e| e.to_string())?;
        let sub = services
            .status
            .subscriber_builder()
            .buffer_size(8)
            .create()
            .map_err(|e| format!("status subscriber: {e:?}"))?;
        Ok(Heartbeats {
            sub,
            _services: services,
            _node: node,
            cfg,
            plant: VecDeque::new(),
            ctrl: VecDeque::new(),
        })
    }

    /// Takes the heartbeats received since the last call.
    pub fn poll(&mut self) {
        while let Ok(Some(s)) = self.sub.receive() {
            let st = *s.payload();
            match st.role {
                0 => {
                    self.plant.push_back((st.samples, st.misses));
                    if self.plant.len() > 300 {
                        self.plant.pop_front();
                    }
                }
                1 => {
                    self.ctrl.push_back((st.samples, st.misses, st.rejected));
                    if self.ctrl.len() > 300 {
                        self.ctrl.pop_front();
                    }
                }
                _ => {}
            }
        }
    }

    /// The plant's misses as of sample `k` (the newest heartbeat at or before it).
    pub fn plant_misses_at(&self, k: u64) -> u64 {
        self.plant
            .iter()
            .rev()
            .find(|(s, _)| *s <= k)
            .or(self.plant.front())
            .map_or(0, |h| h.1)
    }

    /// The controller's (overruns, rejected) as of its sample count `k`.
    pub fn controller_at(&self, k: u64) -> (u64, u64) {
        self.ctrl
            .iter()
            .rev()
            .find(|(s, _, _)| *s <= k)
            .or(self.ctrl.front())
            .map_or((0, 0), |h| (h.1, h.2))
    }

    /// Leaves the iceoryx2 instance; removes its management segment if the daemons are gone.
    pub fn close(self) {
        let cfg = self.cfg.clone();
        drop(self);
        transport::release_domain(&cfg);
    }
}

#[cfg(test)]
mod tests {
    use super::parse_cpu_steal_ticks;

    #[test]
    fn steal_is_the_eighth_number_of_the_cpu_line() {
        let stat = "cpu  227525 33501 12443 46231 374 0 188 466 0 0\n\
                    cpu0 111344 17537 6822 24367 91 0 84 226 0 0\n";
        assert_eq!(parse_cpu_steal_ticks(stat), Some(466));
        // An old kernel's line without the steal column, and no cpu line at all.
        assert_eq!(parse_cpu_steal_ticks("cpu  1 2 3 4 5 6 7\n"), None);
        assert_eq!(parse_cpu_steal_ticks("intr 5\n"), None);
    }
}
