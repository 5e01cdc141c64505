//! The log writer thread: takes [`LogRow`]s from a lock-free SPSC queue filled by the real-time
//! loop and writes the SPEC §7 CSV, feeding the per-move metrics on the way. The real-time loop
//! never blocks on I/O; if the queue is full it counts the row as dropped (reported at the end,
//! and the log is then known to be incomplete).

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use heapless::spsc::Consumer;
use reach_shared::log::{LogRow, LogWriter};
use reach_shared::runner::{MoveMetrics, MoveTracker};

/// Rows the queue holds: 16 s at 1 kHz, far more than the writer ever lags.
pub const QUEUE_CAPACITY: usize = 16_384;

/// What the writer did.
#[derive(Debug)]
pub struct WriterReport {
    pub rows: u64,
    pub moves: Vec<MoveMetrics>,
    pub error: Option<String>,
}

/// Runs until `done` is set and the queue is drained.
pub fn run<W: std::io::Write>(
    mut cons: Consumer<'_, LogRow>,
    mut out: LogWriter<W>,
    done: &AtomicBool,
) -> WriterReport {
    let mut tracker = MoveTracker::new();
    let mut rows = 0u64;
    let mut error: Option<String> = None;
    loop {
        let finishing = done.load(Ordering::Acquire);
        let mut n = 0;
        while let Some(row) = cons.dequeue() {
            tracker.push(&row);
            if error.is_none()
                && let Err(e) = out.write(&row)
            {
                error = Some(format!("writing the log: {e}"));
            }
            rows += 1;
            n += 1;
        }
        if finishing && cons.is_empty() {
            break;
        }
        if n == 0 {
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    if error.is_none()
        && let Err(e) = out.flush()
    {
        error = Some(format!("flushing the log: {e}"));
    }
    WriterReport {
        rows,
        moves: tracker.finish(),
        error,
    }
}
