//! Real-time setup of the calling thread: CPU pinning, SCHED_FIFO, mlockall.
//!
//! Every request is attempted and reported in exactly one log line that says what was granted
//! (or why not); nothing falls back silently. Without privileges (no CAP_SYS_NICE / RLIMIT_RTPRIO,
//! small RLIMIT_MEMLOCK) the process keeps running with what it got, and the line says so.

use std::fmt;

/// What the operator asked for (`--cpu`, `--fifo`, `--mlock`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RtRequest {
    /// Pin the calling thread to this CPU.
    pub cpu: Option<usize>,
    /// SCHED_FIFO at this priority (1..=99) for the calling thread.
    pub fifo: Option<i32>,
    /// mlockall(MCL_CURRENT | MCL_FUTURE).
    pub mlock: bool,
}

/// What was granted.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RtGranted {
    pub cpu: Option<usize>,
    pub fifo: Option<i32>,
    pub mlock: bool,
    /// One human-readable line per request, in order.
    pub lines: Vec<String>,
}

impl fmt::Display for RtGranted {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "cpu={} sched={} mlock={}",
            self.cpu.map_or("any".to_string(), |c| c.to_string()),
            self.fifo
                .map_or("SCHED_OTHER".to_string(), |p| format!("SCHED_FIFO/{p}")),
            if self.mlock { "yes" } else { "no" }
        )
    }
}

fn rlimit(res: libc::__rlimit_resource_t) -> Option<(u64, u64)> {
    let mut r = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: `r` is a valid writable rlimit.
    let rc = unsafe { libc::getrlimit(res, &mut r) };
    (rc == 0).then_some((r.rlim_cur, r.rlim_max))
}

fn fmt_limit(v: u64) -> String {
    if v == libc::RLIM_INFINITY {
        "unlimited".into()
    } else {
        v.to_string()
    }
}

/// Pins the calling thread to `cpu`.
pub fn pin(cpu: usize) -> Result<(), String> {
    let ids = core_affinity::get_core_ids().ok_or("cannot list the CPUs")?;
    let id = ids.iter().find(|c| c.id == cpu).ok_or_else(|| {
        format!(
            "CPU {cpu} is not available to this process (allowed: {:?})",
            ids.iter().map(|c| c.id).collect::<Vec<_>>()
        )
    })?;
    if core_affinity::set_for_current(*id) {
        Ok(())
    } else {
        Err(format!(
            "sched_setaffinity(CPU {cpu}) failed: {}",
            std::io::Error::last_os_error()
        ))
    }
}

/// SCHED_FIFO at `prio` for the calling thread.
pub fn fifo(prio: i32) -> Result<(), String> {
    // SAFETY: plain query of the valid priority range of a valid policy.
    let (lo, hi) = unsafe {
        (
            libc::sched_get_priority_min(libc::SCHED_FIFO),
            libc::sched_get_priority_max(libc::SCHED_FIFO),
        )
    };
    if prio < lo || prio > hi {
        return Err(format!("priority {prio} is outside [{lo}, {hi}]"));
    }
    let p = libc::sched_param {
        sched_priority: prio,
    };
    // SAFETY: `p` is a valid sched_param; pid 0 = the calling thread on Linux.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) };
    if rc == 0 {
        Ok(())
    } else {
        let e = std::io::Error::last_os_error();
        let lim = rlimit(libc::RLIMIT_RTPRIO)
            .map(|(c, m)| format!("RLIMIT_RTPRIO soft {} hard {}", fmt_limit(c), fmt_limit(m)))
            .unwrap_or_default();
        Err(format!(
            "sched_setscheduler(SCHED_FIFO, {prio}) refused: {e} ({lim}; needs CAP_SYS_NICE or \
             LimitRTPRIO>={prio})"
        ))
    }
}

/// Locks all current and future pages in RAM.
pub fn mlock_all() -> Result<(), String> {
    // SAFETY: mlockall takes flags only.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc == 0 {
        Ok(())
    } else {
        let e = std::io::Error::last_os_error();
        let lim = rlimit(libc::RLIMIT_MEMLOCK)
            .map(|(c, m)| format!("RLIMIT_MEMLOCK soft {} hard {}", fmt_limit(c), fmt_limit(m)))
            .unwrap_or_default();
        Err(format!(
            "mlockall(MCL_CURRENT|MCL_FUTURE) refused: {e} ({lim}; needs CAP_IPC_LOCK or \
             LimitMEMLOCK=infinity)"
        ))
    }
}

/// Applies `req` to the calling thread (and, for mlock, the process) and logs one line per
/// request plus one summary line with what was granted. Never fails: what is refused is reported.
pub fn apply(who: &str, req: RtRequest) -> RtGranted {
    let mut g = RtGranted::default();
    if let Some(cpu) = req.cpu {
        match pin(cpu) {
            Ok(()) => {
                g.cpu = Some(cpu);
                g.lines.push(format!("pinned to CPU {cpu}"));
            }
            Err(e) => g.lines.push(format!("NOT pinned: {e}")),
        }
    }
    if let Some(prio) = req.fifo {
        match fifo(prio) {
            Ok(()) => {
                g.fifo = Some(prio);
                g.lines.push(format!("SCHED_FIFO priority {prio} granted"));
            }
            Err(e) => g
                .lines
                .push(format!("NOT real-time, staying SCHED_OTHER: {e}")),
        }
    }
    if req.mlock {
        match mlock_all() {
            Ok(()) => {
                g.mlock = true;
                g.lines.push("memory locked (mlockall)".into());
            }
            Err(e) => g.lines.push(format!("memory NOT locked: {e}")),
        }
    }
    let asked = req.cpu.is_some() || req.fifo.is_some() || req.mlock;
    let all = (req.cpu.is_none() || g.cpu.is_some())
        && (req.fifo.is_none() || g.fifo.is_some())
        && (!req.mlock || g.mlock);
    let detail = if g.lines.is_empty() {
        "nothing requested (no --cpu/--fifo/--mlock)".to_string()
    } else {
        g.lines.join("; ")
    };
    if !asked || all {
        tracing::info!("{who} real-time setup: granted {g} — {detail}");
    } else {
        tracing::warn!("{who} real-time setup: granted only {g} — {detail}");
    }
    g
}
