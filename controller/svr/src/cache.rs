//! One LRU cache of full kernel rows (`f32`, length `n`), shared by every
//! solver that works on the same inputs and γ.
//!
//! Rows are handed out as `Arc`s, so a row that is evicted while a solver still
//! uses it stays valid until that solver drops it. A miss is computed outside
//! the lock; if two solvers miss on the same row at once both compute it (the
//! values are identical) and the first one inserted wins. Evicted rows whose
//! `Arc` is unique are recycled as buffers for the next miss.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use crate::kernel::KernelData;

pub(crate) type Row = Arc<Vec<f32>>;

/// Cache counters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CacheStats {
    /// Row requests answered from the cache.
    pub hits: u64,
    /// Rows computed.
    pub misses: u64,
    /// Most rows the cache may hold.
    pub capacity_rows: usize,
}

struct Lru {
    /// `slots[i]` is row `i` when cached. Index `n` is the list sentinel.
    slots: Vec<Option<Row>>,
    prev: Vec<u32>,
    next: Vec<u32>,
    len: usize,
    spare: Vec<Vec<f32>>,
}

impl Lru {
    fn unlink(&mut self, i: usize) {
        let (p, n) = (self.prev[i], self.next[i]);
        self.next[p as usize] = n;
        self.prev[n as usize] = p;
    }

    /// Appends `i` at the most-recently-used end.
    fn push_back(&mut self, i: usize) {
        let s = self.slots.len() - 1;
        let last = self.prev[s];
        self.next[last as usize] = i as u32;
        self.prev[i] = last;
        self.next[i] = s as u32;
        self.prev[s] = i as u32;
    }

    fn evict_one(&mut self) {
        let s = self.slots.len() - 1;
        let first = self.next[s] as usize;
        if first == s {
            return;
        }
        self.unlink(first);
        self.len -= 1;
        if let Some(row) = self.slots[first].take()
            && let Ok(buf) = Arc::try_unwrap(row)
            && self.spare.len() < 8
        {
            self.spare.push(buf);
        }
    }
}

pub(crate) struct RowCache {
    kd: KernelData,
    lru: Mutex<Lru>,
    capacity: usize,
    hits: AtomicU64,
    misses: AtomicU64,
}

impl RowCache {
    pub(crate) fn new(kd: KernelData, cache_mb: usize) -> RowCache {
        let n = kd.n();
        let row_bytes = (n.max(1) * std::mem::size_of::<f32>()) as u128;
        let capacity =
            ((cache_mb as u128 * (1 << 20)) / row_bytes).clamp(2, n.max(2) as u128) as usize;
        let s = n as u32;
        let lru = Lru {
            slots: vec![None; n + 1],
            prev: vec![s; n + 1],
            next: vec![s; n + 1],
            len: 0,
            spare: Vec::new(),
        };
        RowCache {
            kd,
            lru: Mutex::new(lru),
            capacity,
            hits: AtomicU64::new(0),
            misses: AtomicU64::new(0),
        }
    }

    pub(crate) fn n(&self) -> usize {
        self.kd.n()
    }

    pub(crate) fn kernel(&self) -> &KernelData {
        &self.kd
    }

    fn lock(&self) -> MutexGuard<'_, Lru> {
        // A panic elsewhere cannot leave the list half-updated in a way that
        // matters more than the panic itself; keep going with the data.
        self.lru.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Row `i` if it is cached (marks it most recently used).
    pub(crate) fn lookup(&self, i: usize) -> Option<Row> {
        let mut g = self.lock();
        let r = g.slots[i].clone()?;
        g.unlink(i);
        g.push_back(i);
        drop(g);
        self.hits.fetch_add(1, Ordering::Relaxed);
        Some(r)
    }

    /// Row `i`, computed on a miss (split over the rayon pool when `parallel`).
    pub(crate) fn get(&self, i: usize, parallel: bool) -> Row {
        if let Some(r) = self.lookup(i) {
            return r;
        }
        let spare = self.lock().spare.pop();
        let mut buf = spare.unwrap_or_else(|| vec![0.0f32; self.n()]);
        self.kd.row(i, &mut buf, parallel);
        self.misses.fetch_add(1, Ordering::Relaxed);
        self.insert(i, buf)
    }

    /// Inserts a freshly computed row (or returns the copy another solver
    /// inserted meanwhile).
    pub(crate) fn insert(&self, i: usize, buf: Vec<f32>) -> Row {
        let mut g = self.lock();
        if let Some(r) = g.slots[i].clone() {
            g.unlink(i);
            g.push_back(i);
            if g.spare.len() < 8 {
                g.spare.push(buf);
            }
            return r;
        }
        while g.len >= self.capacity {
            g.evict_one();
        }
        let r = Arc::new(buf);
        g.slots[i] = Some(r.clone());
        g.push_back(i);
        g.len += 1;
        r
    }

    pub(crate) fn stats(&self) -> CacheStats {
        CacheStats {
            hits: self.hits.load(Ordering::Relaxed),
            misses: self.misses.load(Ordering::Relaxed),
            capacity_rows: self.capacity,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lru_evicts_least_recent_and_keeps_rows_valid() {
        let x: Vec<f64> = (0..40).map(|v| v as f64 * 0.1).collect();
        let kd = KernelData::new(&x, 2, 0.5);
        // 20 rows of 20 f32 = 80 bytes each; 0 MB clamps to 2 rows.
        let c = RowCache::new(kd, 0);
        assert_eq!(c.stats().capacity_rows, 2);
        let r0 = c.get(0, false);
        let _r1 = c.get(1, false);
        assert!(c.lookup(0).is_some()); // 0 is now most recent
        let _r2 = c.get(2, false); // evicts 1
        assert!(c.lookup(1).is_none());
        assert!(c.lookup(0).is_some());
        let _r3 = c.get(3, false); // evicts 2
        assert!(c.lookup(2).is_none());
        assert_eq!(r0[0], 1.0);
        let s = c.stats();
        assert_eq!(s.misses, 4);
    }
}
