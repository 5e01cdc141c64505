//! LIBSVM's SMO solver specialised to ε-SVR with a Gaussian kernel.
//!
//! LIBSVM solves ε-SVR as a 2n-variable problem: variables `α_t` (label +1,
//! linear term `ε − y_t`) and `α*_t` (label −1, linear term `ε + y_t`) with
//! `Q = [K −K; −K K]`. Both gradients of a point are functions of one number,
//! `F_t = (Kβ)_t − y_t` with `β = α − α*`:
//!
//! ```text
//! G(α_t)  =  F_t + ε        G(α*_t) = −F_t + ε
//! ```
//!
//! so this solver keeps the state per *point* (`F`, `α`, `α*`) and does the
//! exact LIBSVM algorithm — WSS2 second-order working-set selection (Fan, Chen
//! & Lin 2005), the same two-variable analytic update and clipping, shrinking
//! every `min(2n, 1000)` iterations with the one-time unshrink at `10·tol`,
//! gradient reconstruction from `Ḡ` when the shrunk problem is optimal, the
//! same stopping rule `m(α) − M(α) < tol`, and the same `ρ` and objective —
//! in half the memory traffic and without LIBSVM's per-row gather into a 2n
//! buffer. For each point only the dominant variable can be picked:
//!
//! * as `i` (from `I_up`): `α*` if `α* > 0` (value `−F + ε`), else `α` if
//!   `α < C` (value `−F − ε`) — stored as `uoff ∈ {+ε, −ε, −∞}`;
//! * as `j` (from `I_low`): `α` if `α > 0` (value `F + ε`), else `α*` if
//!   `α* < C` (value `F − ε`) — stored as `loff`;
//!
//! since both variables of a point have the same `Q_ii + Q_jj − 2 y_i y_j Q_ij
//! = 2 − 2K(x_i, x_j)`, the dominated one can never win WSS2.
//!
//! Shrinking is per point: a point leaves the active set when *both* of its
//! variables satisfy LIBSVM's `be_shrunk` test (a slightly larger active set
//! than LIBSVM's, never a different optimum). Instead of LIBSVM's swaps, the
//! solver keeps its active points in ascending original order followed by the
//! shrunk ones (ascending too), so a cached row is brought into solver order by
//! a masked compress rather than a per-element gather, and with everything
//! active (the common case for noisy data) rows are used as they are.

use std::sync::atomic::{AtomicUsize, Ordering};

use rayon::prelude::*;

use crate::cache::{Row, RowCache};
use crate::kernel::Cols;
use crate::simd::{self, COMPRESS_SLACK, NONE, Path};

const INF: f64 = f64::INFINITY;
const TAU: f64 = 1e-12;

/// When bulk work (gradient reconstruction) may be spread over the rayon pool:
/// only while fewer solvers are running than the pool has threads.
pub(crate) struct Par<'a> {
    pub running: &'a AtomicUsize,
    pub threads: usize,
}

impl Par<'_> {
    fn allowed(&self) -> bool {
        self.threads > 1 && self.running.load(Ordering::Relaxed) < self.threads
    }
}

pub(crate) struct Outcome {
    pub coef: Vec<f64>,
    pub bias: f64,
    pub obj: f64,
    pub iterations: usize,
}

#[derive(Clone, Copy)]
struct Var {
    pos: usize,
    /// +1 for `α`, −1 for `α*`.
    sign: f64,
}

struct Smo<'a> {
    n: usize,
    active: usize,
    /// The box constraint C of each point, in solver order (one value for every point unless
    /// the caller passed per-row bounds).
    c: Vec<f64>,
    /// ε of each point, in solver order (one value for every point unless the caller
    /// passed per-row tubes).
    eps: Vec<f64>,
    tol: f64,
    /// Position → original row index.
    perm: Vec<u32>,
    f: Vec<f64>,
    /// `F̄_t = Σ_{α_j = C} C K_tj − Σ_{α*_j = C} C K_tj` (LIBSVM's `G_bar`).
    fbar: Vec<f64>,
    ap: Vec<f64>,
    an: Vec<f64>,
    y: Vec<f64>,
    uoff: Vec<f64>,
    loff: Vec<f64>,
    unshrink: bool,
    /// Bit `o` set ⇔ original row `o` is active.
    mask: Vec<u8>,
    /// Row `i` / row `j` in solver order (`n + COMPRESS_SLACK` long).
    bi: Vec<f32>,
    bj: Vec<f32>,
    /// The inputs in solver order (`d × n`, feature-major) and their squared
    /// norms, for computing the active part of a row directly in solver order.
    xc: Vec<f32>,
    xn: Vec<f32>,
    rows: RowPolicy,
    cache: &'a RowCache,
    path: Path,
    par: &'a Par<'a>,
}

/// Where the active part of a row comes from while some points are shrunk
/// (`REACH_SVR_ROWS=cache|compute|hybrid`; the rows are bit-identical either
/// way, only the speed differs — see `docs/svr.md`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum RowPolicy {
    /// From the shared cache (computing and caching the full row on a miss),
    /// then compressed into solver order.
    Cache,
    /// Computed directly in solver order over the active points only.
    Compute,
    /// Cached if present, else computed over the active points only.
    Hybrid,
}

impl RowPolicy {
    pub(crate) fn from_env() -> RowPolicy {
        match std::env::var("REACH_SVR_ROWS").as_deref() {
            Ok("cache") => RowPolicy::Cache,
            Ok("compute") => RowPolicy::Compute,
            Ok("hybrid") => RowPolicy::Hybrid,
            _ => RowPolicy::Cache,
        }
    }
}

pub(crate) struct Settings {
    pub c: f64,
    pub epsilon: f64,
    pub tol: f64,
    pub shrinking: bool,
    pub max_iter: usize,
    pub path: Path,
    pub rows: RowPolicy,
}

/// Solves one output. `eps_rows`: the tube half-width of each row (original order), or
/// `None` for `s.epsilon` everywhere; `c_rows`: the box constraint of each row, or `None` for
/// `s.c` everywhere.
pub(crate) fn solve(
    cache: &RowCache,
    y: &[f64],
    eps_rows: Option<&[f64]>,
    c_rows: Option<&[f64]>,
    s: &Settings,
    par: &Par<'_>,
) -> Outcome {
    let n = cache.n();
    assert_eq!(y.len(), n, "y must have one value per row of x");
    if let Some(e) = eps_rows {
        assert_eq!(e.len(), n, "eps_rows must have one value per row of x");
    }
    if let Some(c) = c_rows {
        assert_eq!(c.len(), n, "c_rows must have one value per row of x");
    }
    if n == 0 {
        return Outcome {
            coef: Vec::new(),
            bias: 0.0,
            obj: 0.0,
            iterations: 0,
        };
    }
    let mut smo = Smo {
        n,
        active: n,
        c: match c_rows {
            Some(c) => c.to_vec(),
            None => vec![s.c; n],
        },
        eps: match eps_rows {
            Some(e) => e.to_vec(),
            None => vec![s.epsilon; n],
        },
        tol: s.tol,
        perm: (0..n as u32).collect(),
        f: y.iter().map(|&v| -v).collect(),
        fbar: vec![0.0; n],
        ap: vec![0.0; n],
        an: vec![0.0; n],
        y: y.to_vec(),
        uoff: vec![0.0; n],
        loff: vec![0.0; n],
        unshrink: false,
        mask: vec![0xFF; n.div_ceil(8)],
        bi: vec![0.0; n + COMPRESS_SLACK],
        bj: vec![0.0; n + COMPRESS_SLACK],
        xc: Vec::new(),
        xn: Vec::new(),
        rows: s.rows,
        cache,
        path: s.path,
        par,
    };
    for k in 0..n {
        smo.set_offsets(k);
    }
    smo.order_inputs();
    let iterations = smo.run(s.shrinking, s.max_iter);
    let bias = -smo.rho();
    let obj = smo.objective();
    let mut coef = vec![0.0; n];
    for k in 0..n {
        coef[smo.perm[k] as usize] = smo.ap[k] - smo.an[k];
    }
    Outcome {
        coef,
        bias,
        obj,
        iterations,
    }
}

impl Smo<'_> {
    fn set_offsets(&mut self, k: usize) {
        let (a, b, c, e) = (self.ap[k], self.an[k], self.c[k], self.eps[k]);
        self.uoff[k] = if b > 0.0 {
            e
        } else if a < c {
            -e
        } else {
            -INF
        };
        self.loff[k] = if a > 0.0 {
            e
        } else if b < c {
            -e
        } else {
            -INF
        };
    }

    fn row(&self, pos: usize) -> Row {
        self.cache.get(self.perm[pos] as usize, false)
    }

    /// Rebuilds `xc`/`xn` for the current order.
    fn order_inputs(&mut self) {
        let kd = self.cache.kernel();
        let (n, d) = (self.n, kd.d());
        let all = kd.all();
        self.xc.resize(n * d, 0.0);
        self.xn.resize(n, 0.0);
        for k in 0..d {
            let src = &all.cols[k * n..(k + 1) * n];
            for (dst, &p) in self.xc[k * n..(k + 1) * n].iter_mut().zip(&self.perm) {
                *dst = src[p as usize];
            }
        }
        for (dst, &p) in self.xn.iter_mut().zip(&self.perm) {
            *dst = all.norms[p as usize];
        }
    }

    /// The points at positions `from..` in solver order.
    fn ordered_from(&self, from: usize) -> Cols<'_> {
        Cols {
            cols: &self.xc[from..],
            stride: self.n,
            norms: &self.xn[from..],
        }
    }

    /// Writes the active part of the row of the point at `pos`, in solver
    /// order, into `buf[..active]` (only while `active < n`).
    fn active_row_into(&self, pos: usize, buf: &mut [f32]) {
        let a = self.active;
        let orig = self.perm[pos] as usize;
        let cached = match self.rows {
            RowPolicy::Cache => Some(self.cache.get(orig, false)),
            RowPolicy::Hybrid => self.cache.lookup(orig),
            RowPolicy::Compute => None,
        };
        match cached {
            Some(r) => simd::compress(self.path, &r, &self.perm[..a], &self.mask, false, buf),
            None => self
                .cache
                .kernel()
                .row_against(orig, self.ordered_from(0), &mut buf[..a]),
        }
    }

    fn alpha(&self, v: Var) -> f64 {
        if v.sign > 0.0 {
            self.ap[v.pos]
        } else {
            self.an[v.pos]
        }
    }

    fn set_alpha(&mut self, v: Var, a: f64) {
        if v.sign > 0.0 {
            self.ap[v.pos] = a
        } else {
            self.an[v.pos] = a
        }
    }

    /// Re-lays the state out as `[kept points ascending | others ascending]`
    /// by original index; `keep[pos]` says whether position `pos` stays active.
    fn reorder(&mut self, keep: &[bool]) {
        let n = self.n;
        let mut act = vec![false; n];
        let mut from = vec![0u32; n];
        for (pos, &o) in self.perm.iter().enumerate() {
            act[o as usize] = keep[pos];
            from[o as usize] = pos as u32;
        }
        let mut order: Vec<u32> = (0..n as u32).filter(|&o| act[o as usize]).collect();
        self.active = order.len();
        order.extend((0..n as u32).filter(|&o| !act[o as usize]));
        fn permute(v: &mut Vec<f64>, order: &[u32], from: &[u32]) {
            *v = order
                .iter()
                .map(|&o| v[from[o as usize] as usize])
                .collect();
        }
        for v in [
            &mut self.f,
            &mut self.fbar,
            &mut self.ap,
            &mut self.an,
            &mut self.y,
            &mut self.eps,
            &mut self.c,
            &mut self.uoff,
            &mut self.loff,
        ] {
            permute(v, &order, &from);
        }
        self.perm = order;
        self.order_inputs();
        self.mask.fill(0);
        for (o, &a) in act.iter().enumerate() {
            if a {
                self.mask[o / 8] |= 1 << (o % 8);
            }
        }
    }

    /// Makes every point active again (identity order).
    fn activate_all(&mut self) {
        if self.active < self.n {
            self.reorder(&vec![true; self.n]);
        }
        debug_assert!(self.perm.iter().enumerate().all(|(k, &p)| p as usize == k));
    }

    fn run(&mut self, shrinking: bool, max_iter: usize) -> usize {
        let l2 = 2 * self.n;
        let mut counter = l2.min(1000) + 1;
        let mut iter = 0usize;
        let mut up: Option<(f64, usize, f64)> = None;
        while iter < max_iter {
            counter -= 1;
            if counter == 0 {
                counter = l2.min(1000);
                if shrinking {
                    self.do_shrinking();
                    up = None;
                }
            }
            let sel = match self.select(up.take()) {
                Some(s) => s,
                None => {
                    self.reconstruct_gradient();
                    self.activate_all();
                    match self.select(None) {
                        Some(s) => {
                            counter = 1;
                            s
                        }
                        None => break,
                    }
                }
            };
            iter += 1;
            up = Some(self.update(sel));
        }
        if iter >= max_iter && self.active < self.n {
            self.reconstruct_gradient();
            self.activate_all();
        }
        iter
    }

    /// WSS2. `up` is the arg-max over `I_up` if already known. On success the
    /// active part of row `i` in solver order is in `self.bi` (when `active < n`).
    fn select(&mut self, up: Option<(f64, usize, f64)>) -> Option<(Var, Var, Option<Row>)> {
        let (a, n) = (self.active, self.n);
        let (gmax, ip, gmax2) =
            up.unwrap_or_else(|| simd::scan(&self.f[..a], &self.uoff[..a], &self.loff[..a]));
        if ip == NONE {
            return None;
        }
        let i = Var {
            pos: ip,
            sign: if self.an[ip] > 0.0 { -1.0 } else { 1.0 },
        };
        let ki = if a == n { Some(self.row(ip)) } else { None };
        let kis: &[f32] = match &ki {
            Some(r) => &r[..],
            None => {
                let mut buf = std::mem::take(&mut self.bi);
                self.active_row_into(ip, &mut buf);
                self.bi = buf;
                &self.bi[..a]
            }
        };
        let jp = simd::select_low(self.path, &self.f[..a], &self.loff[..a], kis, gmax);
        if gmax + gmax2 < self.tol || jp == NONE {
            return None;
        }
        let j = Var {
            pos: jp,
            sign: if self.ap[jp] > 0.0 { 1.0 } else { -1.0 },
        };
        Some((i, j, ki))
    }

    /// LIBSVM's two-variable update; returns the next arg-max over `I_up`.
    fn update(&mut self, (i, j, ki): (Var, Var, Option<Row>)) -> (f64, usize, f64) {
        // LIBSVM's clipping with a bound per variable (C_i, C_j); with C_i == C_j every branch
        // is the one-C update, bit for bit.
        let (ci, cj) = (self.c[i.pos], self.c[j.pos]);
        let same = j.pos == i.pos;
        let kj = match &ki {
            Some(r) if same => Some(r.clone()),
            Some(_) => Some(self.row(j.pos)),
            None => None,
        };
        let qij = i.sign
            * j.sign
            * match &ki {
                Some(r) => r[j.pos],
                None => self.bi[j.pos],
            } as f64;
        let gi = i.sign * self.f[i.pos] + self.eps[i.pos];
        let gj = j.sign * self.f[j.pos] + self.eps[j.pos];
        let old_ai = self.alpha(i);
        let old_aj = self.alpha(j);
        let (mut ai, mut aj) = (old_ai, old_aj);
        if i.sign != j.sign {
            let mut quad = 1.0 + 1.0 + 2.0 * qij;
            if quad <= 0.0 {
                quad = TAU;
            }
            let delta = (-gi - gj) / quad;
            let diff = ai - aj;
            ai += delta;
            aj += delta;
            if diff > 0.0 {
                if aj < 0.0 {
                    aj = 0.0;
                    ai = diff;
                }
            } else if ai < 0.0 {
                ai = 0.0;
                aj = -diff;
            }
            if diff > ci - cj {
                if ai > ci {
                    ai = ci;
                    aj = ci - diff;
                }
            } else if aj > cj {
                aj = cj;
                ai = cj + diff;
            }
        } else {
            let mut quad = 1.0 + 1.0 - 2.0 * qij;
            if quad <= 0.0 {
                quad = TAU;
            }
            let delta = (gi - gj) / quad;
            let sum = ai + aj;
            ai -= delta;
            aj += delta;
            if sum > ci {
                if ai > ci {
                    ai = ci;
                    aj = sum - ci;
                }
            } else if aj < 0.0 {
                aj = 0.0;
                ai = sum;
            }
            if sum > cj {
                if aj > cj {
                    aj = cj;
                    ai = sum - cj;
                }
            } else if ai < 0.0 {
                ai = 0.0;
                aj = sum;
            }
        }
        let was_upper_i = old_ai >= ci;
        let was_upper_j = old_aj >= cj;
        self.set_alpha(i, ai);
        self.set_alpha(j, aj);
        self.set_offsets(i.pos);
        self.set_offsets(j.pos);
        let di = i.sign * (ai - old_ai);
        let dj = j.sign * (aj - old_aj);
        let (a, n) = (self.active, self.n);
        if a < n && !same {
            let mut buf = std::mem::take(&mut self.bj);
            self.active_row_into(j.pos, &mut buf);
            self.bj = buf;
        }
        let (kis, kjs): (&[f32], &[f32]) = match (&ki, &kj) {
            (Some(ri), Some(rj)) => (&ri[..], &rj[..]),
            _ if same => (&self.bi[..a], &self.bi[..a]),
            _ => (&self.bi[..a], &self.bj[..a]),
        };
        let up = simd::update_scan(
            self.path,
            &mut self.f[..a],
            &self.uoff[..a],
            &self.loff[..a],
            kis,
            di,
            kjs,
            dj,
        );
        for (v, was, now, row, use_j, c) in [
            (i, was_upper_i, ai >= ci, &ki, false, ci),
            (j, was_upper_j, aj >= cj, &kj, !same, cj),
        ] {
            if was != now {
                let s = if now { c } else { -c };
                match row {
                    Some(r) => simd::axpy(&mut self.fbar, r, s * v.sign),
                    None => {
                        // Complete the row over the shrunk points, in solver order.
                        let mut buf =
                            std::mem::take(if use_j { &mut self.bj } else { &mut self.bi });
                        let orig = self.perm[v.pos] as usize;
                        self.cache
                            .kernel()
                            .row_against(orig, self.ordered_from(a), &mut buf[a..n]);
                        simd::axpy(&mut self.fbar, &buf[..n], s * v.sign);
                        if use_j {
                            self.bj = buf;
                        } else {
                            self.bi = buf;
                        }
                    }
                }
            }
        }
        up
    }

    fn be_shrunk(&self, k: usize, g1: f64, g2: f64) -> bool {
        let (f, e, c) = (self.f[k], self.eps[k], self.c[k]);
        let plus = if self.ap[k] >= c {
            -f - e > g1
        } else if self.ap[k] <= 0.0 {
            f + e > g2
        } else {
            false
        };
        let minus = if self.an[k] >= c {
            f - e > g2
        } else if self.an[k] <= 0.0 {
            -f + e > g1
        } else {
            false
        };
        plus && minus
    }

    fn do_shrinking(&mut self) {
        let a = self.active;
        let (g1, _, g2) = simd::scan(&self.f[..a], &self.uoff[..a], &self.loff[..a]);
        if !self.unshrink && g1 + g2 <= self.tol * 10.0 {
            self.unshrink = true;
            self.reconstruct_gradient();
            self.activate_all();
        }
        let keep: Vec<bool> = (0..self.n)
            .map(|k| k < self.active && !self.be_shrunk(k, g1, g2))
            .collect();
        if keep.iter().filter(|&&b| b).count() < self.active {
            self.reorder(&keep);
        }
    }

    /// Free part of `β` at position `k` (0 when both variables are at bounds).
    fn beta_free(&self, k: usize) -> f64 {
        let c = self.c[k];
        let free = |a: f64| if a > 0.0 && a < c { a } else { 0.0 };
        free(self.ap[k]) - free(self.an[k])
    }

    fn reconstruct_gradient(&mut self) {
        let (a, n) = (self.active, self.n);
        if a == n {
            return;
        }
        for k in a..n {
            self.f[k] = self.fbar[k] - self.y[k];
        }
        let free: Vec<(usize, f64)> = (0..a)
            .filter_map(|k| {
                let b = self.beta_free(k);
                (b != 0.0).then_some((k, b))
            })
            .collect();
        if free.is_empty() {
            return;
        }
        let par = self.par.allowed();
        let cache = self.cache;
        let perm = &self.perm;
        if n - a <= free.len() {
            // One row per shrunk point, dotted with the free coefficients.
            let dot = |k: usize| -> f64 {
                let r = cache.get(perm[k] as usize, false);
                let mut s = 0.0;
                for &(p, b) in &free {
                    s += b * r[perm[p] as usize] as f64;
                }
                s
            };
            let tail = &mut self.f[a..n];
            if par {
                tail.par_iter_mut()
                    .enumerate()
                    .for_each(|(t, v)| *v += dot(a + t));
            } else {
                for (t, v) in tail.iter_mut().enumerate() {
                    *v += dot(a + t);
                }
            }
        } else {
            // One row per free point, added to the shrunk points in order.
            const BATCH: usize = 32;
            for chunk in free.chunks(BATCH) {
                let rows: Vec<Row> = if par {
                    chunk
                        .par_iter()
                        .map(|&(p, _)| cache.get(perm[p] as usize, false))
                        .collect()
                } else {
                    chunk
                        .iter()
                        .map(|&(p, _)| cache.get(perm[p] as usize, false))
                        .collect()
                };
                for (&(_, b), r) in chunk.iter().zip(&rows) {
                    simd::compress(self.path, r, &perm[a..n], &self.mask, true, &mut self.bj);
                    simd::axpy(&mut self.f[a..n], &self.bj[..n - a], b);
                }
            }
        }
    }

    fn rho(&self) -> f64 {
        let (mut ub, mut lb, mut sum, mut nfree) = (INF, -INF, 0.0, 0usize);
        debug_assert_eq!(self.active, self.n);
        for k in 0..self.n {
            let (f, e, c) = (self.f[k], self.eps[k], self.c[k]);
            // α (y = +1): yG = F + ε.
            let yg = f + e;
            if self.ap[k] >= c {
                lb = lb.max(yg);
            } else if self.ap[k] <= 0.0 {
                ub = ub.min(yg);
            } else {
                nfree += 1;
                sum += yg;
            }
            // α* (y = −1): yG = −G = F − ε.
            let yg = f - e;
            if self.an[k] >= c {
                ub = ub.min(yg);
            } else if self.an[k] <= 0.0 {
                lb = lb.max(yg);
            } else {
                nfree += 1;
                sum += yg;
            }
        }
        if nfree > 0 {
            sum / nfree as f64
        } else {
            (ub + lb) / 2.0
        }
    }

    /// LIBSVM's `Σ α_v (G_v + p_v) / 2` over all 2n variables.
    fn objective(&self) -> f64 {
        let mut v = 0.0;
        for k in 0..self.n {
            let (f, y, e) = (self.f[k], self.y[k], self.eps[k]);
            v += self.ap[k] * (f + e + e - y);
            v += self.an[k] * (-f + e + e + y);
        }
        v / 2.0
    }
}
