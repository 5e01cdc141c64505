//! The per-iteration O(active) loops of the SMO solver.
//!
//! Each loop exists twice: explicit AVX2 (`std::arch`, picked at run time) and
//! a portable version that follows exactly the same 16-lane structure and the
//! same IEEE operations, so both produce bit-identical results (the arg-max /
//! arg-min of each lane is the first best element of that lane, and lanes are
//! merged with ties going to the smaller index).
//!
//! WSS2's `argmin −gd²/quad` is evaluated without a division: candidate `a`
//! beats the lane's best `b` when `gd_a² · quad_b > gd_b² · quad_a`.
//!
//! The loops read kernel rows contiguously: the solver keeps its active points
//! in ascending original order (and its shrunk points after them, ascending
//! too), so the row in solver order is the cached row *compressed* by the
//! active mask, then by its complement ([`compress`]); AVX2 does that eight
//! floats at a time with a permute table.

/// Marks "no index".
pub(crate) const NONE: usize = usize::MAX;
const LANES: usize = 16;
const TAU: f64 = 1e-12;
/// Slack a [`compress`] output needs past its last element.
pub(crate) const COMPRESS_SLACK: usize = 16;

/// Which implementation of the solver loops to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Path {
    Portable,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl Path {
    /// The best path this CPU supports. `REACH_SVR_SIMD=portable|avx2` caps it
    /// (for measurements and tests; every path gives identical results).
    pub(crate) fn detect() -> Path {
        #[cfg(target_arch = "x86_64")]
        {
            let cap = std::env::var("REACH_SVR_SIMD").unwrap_or_default();
            if cap == "portable" {
                return Path::Portable;
            }
            if cap != "avx2"
                && std::is_x86_feature_detected!("avx512f")
                && std::is_x86_feature_detected!("avx2")
            {
                return Path::Avx512;
            }
            if std::is_x86_feature_detected!("avx2") {
                return Path::Avx2;
            }
        }
        Path::Portable
    }

    /// Every path this CPU can run (for tests).
    #[cfg(test)]
    pub(crate) fn all() -> Vec<Path> {
        let mut v = vec![Path::Portable];
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx2") {
                v.push(Path::Avx2);
            }
            if std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("avx2") {
                v.push(Path::Avx512);
            }
        }
        v
    }
}

/// Merges per-lane `(value, index)` maxima; ties go to the smaller index.
fn merge_max(best: [f64; LANES], idx: [usize; LANES]) -> (f64, usize) {
    let (mut b, mut bi) = (f64::NEG_INFINITY, NONE);
    for l in 0..LANES {
        if idx[l] != NONE && (bi == NONE || best[l] > b || (best[l] == b && idx[l] < bi)) {
            b = best[l];
            bi = idx[l];
        }
    }
    (b, bi)
}

/// `(max_k uoff[k] − f[k], its first index, max_k f[k] + loff[k])`; index
/// `NONE` when every value is −∞. Runs after shrinking: portable code only.
pub(crate) fn scan(f: &[f64], uoff: &[f64], loff: &[f64]) -> (f64, usize, f64) {
    let n = f.len();
    let (uoff, loff) = (&uoff[..n], &loff[..n]);
    let mut best = [f64::NEG_INFINITY; LANES];
    let mut idx = [NONE; LANES];
    let mut g2 = f64::NEG_INFINITY;
    for k in 0..n {
        let l = k % LANES;
        let u = uoff[k] - f[k];
        if u > best[l] {
            best[l] = u;
            idx[l] = k;
        }
        let low = f[k] + loff[k];
        if low > g2 {
            g2 = low;
        }
    }
    let (b, i) = merge_max(best, idx);
    (b, i, g2)
}

fn max_of(v: [f64; LANES]) -> f64 {
    let mut m = f64::NEG_INFINITY;
    for x in v {
        if x > m {
            m = x;
        }
    }
    m
}

/// `f[k] += di·ki[k] + dj·kj[k]` for all `k`, fused with what the next
/// working-set selection needs: `(max uoff[k] − f[k], first index, max f[k] + loff[k])`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn update_scan(
    path: Path,
    f: &mut [f64],
    uoff: &[f64],
    loff: &[f64],
    ki: &[f32],
    di: f64,
    kj: &[f32],
    dj: f64,
) -> (f64, usize, f64) {
    let n = f.len();
    let (uoff, loff, ki, kj) = (&uoff[..n], &loff[..n], &ki[..n], &kj[..n]);
    let mut best = [f64::NEG_INFINITY; LANES];
    let mut idx = [NONE; LANES];
    let mut g2 = [f64::NEG_INFINITY; LANES];
    let full = match path {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Path::Avx2` is only produced after runtime detection of AVX2;
        // all slices have length `n`.
        Path::Avx2 => unsafe {
            avx2::update_scan(f, uoff, loff, ki, di, kj, dj, &mut best, &mut idx, &mut g2)
        },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Path::Avx512` is only produced after runtime detection of
        // AVX-512F; all slices have length `n`.
        Path::Avx512 => unsafe {
            avx512::update_scan(f, uoff, loff, ki, di, kj, dj, &mut best, &mut idx, &mut g2)
        },
        Path::Portable => 0,
    };
    for k in full..n {
        let l = k % LANES;
        let v = f[k] + di * ki[k] as f64 + dj * kj[k] as f64;
        f[k] = v;
        let u = uoff[k] - v;
        if u > best[l] {
            best[l] = u;
            idx[l] = k;
        }
        let low = v + loff[k];
        g2[l] = if low > g2[l] { low } else { g2[l] };
    }
    let (b, i) = merge_max(best, idx);
    (b, i, max_of(g2))
}

/// Second half of WSS2 for the chosen `i` (row `ki`, `gmax = −y_i G_i`):
/// over `k`, `gd = gmax + f[k] + loff[k]`, `quad = 1 + 1 − 2·ki[k]` (≤ 0 → τ);
/// returns `argmin_{gd>0} −gd²/quad` (first index on ties; `NONE` if no `gd > 0`).
pub(crate) fn select_low(path: Path, f: &[f64], loff: &[f64], ki: &[f32], gmax: f64) -> usize {
    let n = f.len();
    let (loff, ki) = (&loff[..n], &ki[..n]);
    let mut num = [0.0f64; LANES];
    let mut den = [1.0f64; LANES];
    let mut idx = [NONE; LANES];
    let full = match path {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Path::Avx2` is only produced after runtime detection of AVX2;
        // all slices have length `n`.
        Path::Avx2 => unsafe { avx2::select_low(f, loff, ki, gmax, &mut num, &mut den, &mut idx) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Path::Avx512` is only produced after runtime detection of
        // AVX-512F; all slices have length `n`.
        Path::Avx512 => unsafe {
            avx512::select_low(f, loff, ki, gmax, &mut num, &mut den, &mut idx)
        },
        Path::Portable => 0,
    };
    for k in full..n {
        let l = k % LANES;
        let gd = gmax + (f[k] + loff[k]);
        let q = 2.0 - 2.0 * ki[k] as f64;
        let q = if q > 0.0 { q } else { TAU };
        let nm = if gd > 0.0 { gd * gd } else { 0.0 };
        if nm * den[l] > num[l] * q {
            num[l] = nm;
            den[l] = q;
            idx[l] = k;
        }
    }
    let (mut bn, mut bd, mut bi) = (0.0, 1.0, NONE);
    for l in 0..LANES {
        if idx[l] != NONE {
            let (a, b) = (num[l] * bd, bn * den[l]);
            if bi == NONE || a > b || (a == b && idx[l] < bi) {
                (bn, bd, bi) = (num[l], den[l], idx[l]);
            }
        }
    }
    bi
}

/// `acc[k] += a · row[k]`.
pub(crate) fn axpy(acc: &mut [f64], row: &[f32], a: f64) {
    for (v, &r) in acc.iter_mut().zip(row) {
        *v += a * r as f64;
    }
}

/// Writes `row[perm[k]]` to `out[k]` for `k < perm.len()`, where `perm` must
/// be the ascending list of the indices whose bit in `mask` equals `!invert`
/// (bit `i` of `mask` is `mask[i / 8] >> (i % 8) & 1`). `out` needs
/// [`COMPRESS_SLACK`] spare elements past `perm.len()`.
pub(crate) fn compress(
    path: Path,
    row: &[f32],
    perm: &[u32],
    mask: &[u8],
    invert: bool,
    out: &mut [f32],
) {
    assert!(out.len() >= perm.len() + COMPRESS_SLACK);
    assert!(mask.len() * 8 >= row.len());
    match path {
        #[cfg(target_arch = "x86_64")]
        Path::Avx2 => {
            // SAFETY: AVX2 was detected; `out` has the slack asserted above and
            // the mask covers `row` (asserted above).
            let w = unsafe { avx2::compress(row, mask, invert, out) };
            debug_assert_eq!(w, perm.len());
            debug_assert!(
                perm.iter()
                    .enumerate()
                    .all(|(k, &p)| out[k] == row[p as usize])
            );
        }
        #[cfg(target_arch = "x86_64")]
        Path::Avx512 => {
            // SAFETY: AVX-512F was detected; `out` has the slack asserted above
            // and the mask covers `row` (asserted above).
            let w = unsafe { avx512::compress(row, mask, invert, out) };
            debug_assert_eq!(w, perm.len());
            debug_assert!(
                perm.iter()
                    .enumerate()
                    .all(|(k, &p)| out[k] == row[p as usize])
            );
        }
        Path::Portable => {
            for (o, &p) in out.iter_mut().zip(perm) {
                *o = row[p as usize];
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    //! AVX2 bodies. The loops process the largest multiple of `LANES` (16)
    //! elements as four independent 4-wide vectors (lane `l` of vector `u` is
    //! portable lane `4u + l`), so the loop-carried compare/blend chains of the
    //! running arg-max/arg-min overlap; they return how many elements they did
    //! and the caller finishes the tail with the same per-lane state.
    //!
    //! Safety contract for every function here: the CPU supports AVX2 and the
    //! slices have the lengths documented by the caller.

    use super::{LANES, NONE, TAU};
    use std::arch::x86_64::*;

    const V: usize = LANES / 4;

    /// `LUT[m]` lists the set bits of `m` first (ascending), for `vpermps`.
    static LUT: [[u32; 8]; 256] = {
        let mut t = [[0u32; 8]; 256];
        let mut m = 0;
        while m < 256 {
            let (mut w, mut b) = (0, 0);
            while b < 8 {
                if (m >> b) & 1 == 1 {
                    t[m][w] = b as u32;
                    w += 1;
                }
                b += 1;
            }
            m += 1;
        }
        t
    };

    #[inline(always)]
    unsafe fn cvt4(p: *const f32) -> __m256d {
        // SAFETY: the caller guarantees 4 readable floats at `p`; AVX is enabled.
        unsafe { _mm256_cvtps_pd(_mm_loadu_ps(p)) }
    }

    #[inline(always)]
    unsafe fn load_f64(s: &[f64; LANES]) -> [__m256d; V] {
        // SAFETY: `s` holds `LANES = 4·V` f64.
        std::array::from_fn(|u| unsafe { _mm256_loadu_pd(s.as_ptr().add(4 * u)) })
    }

    #[inline(always)]
    unsafe fn store_f64(v: [__m256d; V], s: &mut [f64; LANES]) {
        for (u, x) in v.into_iter().enumerate() {
            // SAFETY: `s` holds `LANES = 4·V` f64.
            unsafe { _mm256_storeu_pd(s.as_mut_ptr().add(4 * u), x) };
        }
    }

    #[inline(always)]
    unsafe fn load_idx(s: &[usize; LANES]) -> [__m256i; V] {
        let t: [i64; LANES] = std::array::from_fn(|l| if s[l] == NONE { -1 } else { s[l] as i64 });
        // SAFETY: `t` holds `LANES = 4·V` i64.
        std::array::from_fn(|u| unsafe {
            _mm256_loadu_si256(t.as_ptr().add(4 * u) as *const __m256i)
        })
    }

    #[inline(always)]
    unsafe fn store_idx(v: [__m256i; V], s: &mut [usize; LANES]) {
        let mut t = [0i64; LANES];
        for (u, x) in v.into_iter().enumerate() {
            // SAFETY: `t` holds `LANES = 4·V` i64.
            unsafe { _mm256_storeu_si256(t.as_mut_ptr().add(4 * u) as *mut __m256i, x) };
        }
        for l in 0..LANES {
            s[l] = if t[l] < 0 { NONE } else { t[l] as usize };
        }
    }

    #[inline(always)]
    unsafe fn blend_idx(a: __m256i, b: __m256i, m: __m256d) -> __m256i {
        // SAFETY: register-only AVX2 operations (enabled in the caller).
        unsafe {
            _mm256_castpd_si256(_mm256_blendv_pd(
                _mm256_castsi256_pd(a),
                _mm256_castsi256_pd(b),
                m,
            ))
        }
    }

    #[inline(always)]
    unsafe fn lane_ids() -> [__m256i; V] {
        std::array::from_fn(|u| {
            let b = 4 * u as i64;
            // SAFETY: register-only AVX operation (enabled in the caller).
            unsafe { _mm256_set_epi64x(b + 3, b + 2, b + 1, b) }
        })
    }

    /// Contract: `uoff`, `loff`, `ki`, `kj` have at least `f.len()` elements.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn update_scan(
        f: &mut [f64],
        uoff: &[f64],
        loff: &[f64],
        ki: &[f32],
        di: f64,
        kj: &[f32],
        dj: f64,
        best: &mut [f64; LANES],
        idx: &mut [usize; LANES],
        g2: &mut [f64; LANES],
    ) -> usize {
        let full = f.len() / LANES * LANES;
        // SAFETY: all offsets are `< full <= f.len()` and the other slices are at
        // least that long (contract).
        unsafe {
            let (vdi, vdj) = (_mm256_set1_pd(di), _mm256_set1_pd(dj));
            let mut vb = load_f64(best);
            let mut vi = load_idx(idx);
            let mut vg2 = load_f64(g2);
            let mut cur = lane_ids();
            let step = _mm256_set1_epi64x(LANES as i64);
            let fp = f.as_mut_ptr();
            let mut k = 0;
            while k < full {
                for u in 0..V {
                    let o = k + 4 * u;
                    let a = cvt4(ki.as_ptr().add(o));
                    let b = cvt4(kj.as_ptr().add(o));
                    let v = _mm256_add_pd(
                        _mm256_add_pd(_mm256_loadu_pd(fp.add(o)), _mm256_mul_pd(vdi, a)),
                        _mm256_mul_pd(vdj, b),
                    );
                    _mm256_storeu_pd(fp.add(o), v);
                    let up = _mm256_sub_pd(_mm256_loadu_pd(uoff.as_ptr().add(o)), v);
                    let m = _mm256_cmp_pd::<_CMP_GT_OQ>(up, vb[u]);
                    vb[u] = _mm256_blendv_pd(vb[u], up, m);
                    vi[u] = blend_idx(vi[u], cur[u], m);
                    cur[u] = _mm256_add_epi64(cur[u], step);
                    let low = _mm256_add_pd(v, _mm256_loadu_pd(loff.as_ptr().add(o)));
                    // max_pd(a, b) = a > b ? a : b, as in the portable code.
                    vg2[u] = _mm256_max_pd(low, vg2[u]);
                }
                k += LANES;
            }
            store_f64(vb, best);
            store_idx(vi, idx);
            store_f64(vg2, g2);
        }
        full
    }

    /// Contract: `loff`, `ki` have at least `f.len()` elements.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn select_low(
        f: &[f64],
        loff: &[f64],
        ki: &[f32],
        gmax: f64,
        num: &mut [f64; LANES],
        den: &mut [f64; LANES],
        idx: &mut [usize; LANES],
    ) -> usize {
        let full = f.len() / LANES * LANES;
        // SAFETY: all offsets are `< full <= f.len()` and the other slices are at
        // least that long (contract).
        unsafe {
            let vg = _mm256_set1_pd(gmax);
            let two = _mm256_set1_pd(2.0);
            let zero = _mm256_setzero_pd();
            let tau = _mm256_set1_pd(TAU);
            let mut vn = load_f64(num);
            let mut vd = load_f64(den);
            let mut vi = load_idx(idx);
            let mut cur = _mm256_set_epi64x(3, 2, 1, 0);
            let step = _mm256_set1_epi64x(LANES as i64);
            let offs: [__m256i; V] = std::array::from_fn(|u| _mm256_set1_epi64x(4 * u as i64));
            let mut k = 0;
            while k < full {
                for u in 0..V {
                    let o = k + 4 * u;
                    let low = _mm256_add_pd(
                        _mm256_loadu_pd(f.as_ptr().add(o)),
                        _mm256_loadu_pd(loff.as_ptr().add(o)),
                    );
                    let gd = _mm256_add_pd(vg, low);
                    let kv = cvt4(ki.as_ptr().add(o));
                    let q = _mm256_sub_pd(two, _mm256_mul_pd(two, kv));
                    let q = _mm256_blendv_pd(tau, q, _mm256_cmp_pd::<_CMP_GT_OQ>(q, zero));
                    let nm =
                        _mm256_and_pd(_mm256_mul_pd(gd, gd), _mm256_cmp_pd::<_CMP_GT_OQ>(gd, zero));
                    let m = _mm256_cmp_pd::<_CMP_GT_OQ>(
                        _mm256_mul_pd(nm, vd[u]),
                        _mm256_mul_pd(vn[u], q),
                    );
                    vn[u] = _mm256_blendv_pd(vn[u], nm, m);
                    vd[u] = _mm256_blendv_pd(vd[u], q, m);
                    vi[u] = blend_idx(vi[u], _mm256_add_epi64(cur, offs[u]), m);
                }
                cur = _mm256_add_epi64(cur, step);
                k += LANES;
            }
            store_f64(vn, num);
            store_f64(vd, den);
            store_idx(vi, idx);
        }
        full
    }

    /// Contract: `mask.len() * 8 >= row.len()` and `out` has room for every
    /// selected element plus 8. Returns the number written.
    #[target_feature(enable = "avx2,popcnt")]
    pub(super) unsafe fn compress(
        row: &[f32],
        mask: &[u8],
        invert: bool,
        out: &mut [f32],
    ) -> usize {
        let n = row.len();
        let groups = n / 8;
        let flip = if invert { 0xFF } else { 0 };
        let mut w = 0usize;
        // SAFETY: group `g` reads `row[8g..8g+8]` (`8g + 8 <= n`) and writes 8
        // floats at `out[w..]` where `w` counts the selected elements so far, so
        // `w + 8 <= selected + 8 <= out.len()` (contract).
        unsafe {
            for (g, &mb) in mask.iter().take(groups).enumerate() {
                let m = (mb ^ flip) as usize;
                let ix = _mm256_loadu_si256(LUT[m].as_ptr() as *const __m256i);
                let v = _mm256_loadu_ps(row.as_ptr().add(8 * g));
                _mm256_storeu_ps(out.as_mut_ptr().add(w), _mm256_permutevar8x32_ps(v, ix));
                w += m.count_ones() as usize;
            }
        }
        for i in groups * 8..n {
            if ((mask[i / 8] ^ flip) >> (i % 8)) & 1 == 1 {
                out[w] = row[i];
                w += 1;
            }
        }
        w
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    //! AVX-512F bodies: the same 16 lanes as two 8-wide vectors (lane `l` of
    //! vector `u` is portable lane `8u + l`), compares into mask registers.
    //!
    //! Safety contract for every function here: the CPU supports AVX-512F and
    //! the slices have the lengths documented by the caller.

    use super::{LANES, NONE, TAU};
    use std::arch::x86_64::*;

    const V: usize = LANES / 8;

    #[inline(always)]
    unsafe fn cvt8(p: *const f32) -> __m512d {
        // SAFETY: the caller guarantees 8 readable floats at `p`.
        unsafe { _mm512_cvtps_pd(_mm256_loadu_ps(p)) }
    }

    #[inline(always)]
    unsafe fn load_f64(s: &[f64; LANES]) -> [__m512d; V] {
        // SAFETY: `s` holds `LANES = 8·V` f64.
        std::array::from_fn(|u| unsafe { _mm512_loadu_pd(s.as_ptr().add(8 * u)) })
    }

    #[inline(always)]
    unsafe fn store_f64(v: [__m512d; V], s: &mut [f64; LANES]) {
        for (u, x) in v.into_iter().enumerate() {
            // SAFETY: `s` holds `LANES = 8·V` f64.
            unsafe { _mm512_storeu_pd(s.as_mut_ptr().add(8 * u), x) };
        }
    }

    #[inline(always)]
    unsafe fn load_idx(s: &[usize; LANES]) -> [__m512i; V] {
        let t: [i64; LANES] = std::array::from_fn(|l| if s[l] == NONE { -1 } else { s[l] as i64 });
        // SAFETY: `t` holds `LANES = 8·V` i64.
        std::array::from_fn(|u| unsafe {
            _mm512_loadu_si512(t.as_ptr().add(8 * u) as *const __m512i)
        })
    }

    #[inline(always)]
    unsafe fn store_idx(v: [__m512i; V], s: &mut [usize; LANES]) {
        let mut t = [0i64; LANES];
        for (u, x) in v.into_iter().enumerate() {
            // SAFETY: `t` holds `LANES = 8·V` i64.
            unsafe { _mm512_storeu_si512(t.as_mut_ptr().add(8 * u) as *mut __m512i, x) };
        }
        for l in 0..LANES {
            s[l] = if t[l] < 0 { NONE } else { t[l] as usize };
        }
    }

    #[inline(always)]
    unsafe fn lane_ids() -> [__m512i; V] {
        std::array::from_fn(|u| {
            let b = 8 * u as i64;
            // SAFETY: register-only AVX-512F operation (enabled in the caller).
            unsafe { _mm512_set_epi64(b + 7, b + 6, b + 5, b + 4, b + 3, b + 2, b + 1, b) }
        })
    }

    /// Contract: `uoff`, `loff`, `ki`, `kj` have at least `f.len()` elements.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn update_scan(
        f: &mut [f64],
        uoff: &[f64],
        loff: &[f64],
        ki: &[f32],
        di: f64,
        kj: &[f32],
        dj: f64,
        best: &mut [f64; LANES],
        idx: &mut [usize; LANES],
        g2: &mut [f64; LANES],
    ) -> usize {
        let full = f.len() / LANES * LANES;
        // SAFETY: all offsets are `< full <= f.len()` and the other slices are at
        // least that long (contract).
        unsafe {
            let (vdi, vdj) = (_mm512_set1_pd(di), _mm512_set1_pd(dj));
            let mut vb = load_f64(best);
            let mut vi = load_idx(idx);
            let mut vg2 = load_f64(g2);
            let mut cur = lane_ids();
            let step = _mm512_set1_epi64(LANES as i64);
            let fp = f.as_mut_ptr();
            let mut k = 0;
            while k < full {
                for u in 0..V {
                    let o = k + 8 * u;
                    let a = cvt8(ki.as_ptr().add(o));
                    let b = cvt8(kj.as_ptr().add(o));
                    let v = _mm512_add_pd(
                        _mm512_add_pd(_mm512_loadu_pd(fp.add(o)), _mm512_mul_pd(vdi, a)),
                        _mm512_mul_pd(vdj, b),
                    );
                    _mm512_storeu_pd(fp.add(o), v);
                    let up = _mm512_sub_pd(_mm512_loadu_pd(uoff.as_ptr().add(o)), v);
                    let m = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(up, vb[u]);
                    vb[u] = _mm512_mask_blend_pd(m, vb[u], up);
                    vi[u] = _mm512_mask_blend_epi64(m, vi[u], cur[u]);
                    cur[u] = _mm512_add_epi64(cur[u], step);
                    let low = _mm512_add_pd(v, _mm512_loadu_pd(loff.as_ptr().add(o)));
                    // a > b ? a : b, as in the portable code.
                    let mg = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(low, vg2[u]);
                    vg2[u] = _mm512_mask_blend_pd(mg, vg2[u], low);
                }
                k += LANES;
            }
            store_f64(vb, best);
            store_idx(vi, idx);
            store_f64(vg2, g2);
        }
        full
    }

    /// Contract: `mask.len() * 8 >= row.len()` and `out` has room for every
    /// selected element plus 16. Returns the number written.
    #[target_feature(enable = "avx512f,popcnt")]
    pub(super) unsafe fn compress(
        row: &[f32],
        mask: &[u8],
        invert: bool,
        out: &mut [f32],
    ) -> usize {
        let n = row.len();
        let groups = n / 16;
        let flip: u16 = if invert { 0xFFFF } else { 0 };
        let mut w = 0usize;
        // SAFETY: group `g` reads `row[16g..16g+16]` (`16g + 16 <= n`) and mask
        // bytes `2g, 2g+1` (`< n/8 <= mask.len()`), and writes 16 floats at
        // `out[w..]` where `w` counts the selected elements so far, so
        // `w + 16 <= selected + 16 <= out.len()` (contract).
        unsafe {
            for g in 0..groups {
                let m = u16::from_le_bytes([mask[2 * g], mask[2 * g + 1]]) ^ flip;
                let v = _mm512_loadu_ps(row.as_ptr().add(16 * g));
                _mm512_storeu_ps(out.as_mut_ptr().add(w), _mm512_maskz_compress_ps(m, v));
                w += m.count_ones() as usize;
            }
        }
        let flip = flip as u8;
        for i in groups * 16..n {
            if ((mask[i / 8] ^ flip) >> (i % 8)) & 1 == 1 {
                out[w] = row[i];
                w += 1;
            }
        }
        w
    }

    /// Contract: `loff`, `ki` have at least `f.len()` elements.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn select_low(
        f: &[f64],
        loff: &[f64],
        ki: &[f32],
        gmax: f64,
        num: &mut [f64; LANES],
        den: &mut [f64; LANES],
        idx: &mut [usize; LANES],
    ) -> usize {
        let full = f.len() / LANES * LANES;
        // SAFETY: all offsets are `< full <= f.len()` and the other slices are at
        // least that long (contract).
        unsafe {
            let vg = _mm512_set1_pd(gmax);
            let two = _mm512_set1_pd(2.0);
            let zero = _mm512_setzero_pd();
            let tau = _mm512_set1_pd(TAU);
            let mut vn = load_f64(num);
            let mut vd = load_f64(den);
            let mut vi = load_idx(idx);
            let mut cur = lane_ids();
            let step = _mm512_set1_epi64(LANES as i64);
            let mut k = 0;
            while k < full {
                for u in 0..V {
                    let o = k + 8 * u;
                    let low = _mm512_add_pd(
                        _mm512_loadu_pd(f.as_ptr().add(o)),
                        _mm512_loadu_pd(loff.as_ptr().add(o)),
                    );
                    let gd = _mm512_add_pd(vg, low);
                    let kv = cvt8(ki.as_ptr().add(o));
                    let q = _mm512_sub_pd(two, _mm512_mul_pd(two, kv));
                    let q = _mm512_mask_blend_pd(_mm512_cmp_pd_mask::<_CMP_GT_OQ>(q, zero), tau, q);
                    let nm =
                        _mm512_maskz_mul_pd(_mm512_cmp_pd_mask::<_CMP_GT_OQ>(gd, zero), gd, gd);
                    let m = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(
                        _mm512_mul_pd(nm, vd[u]),
                        _mm512_mul_pd(vn[u], q),
                    );
                    vn[u] = _mm512_mask_blend_pd(m, vn[u], nm);
                    vd[u] = _mm512_mask_blend_pd(m, vd[u], q);
                    vi[u] = _mm512_mask_blend_epi64(m, vi[u], cur[u]);
                    cur[u] = _mm512_add_epi64(cur[u], step);
                }
                k += LANES;
            }
            store_f64(vn, num);
            store_f64(vd, den);
            store_idx(vi, idx);
        }
        full
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paths() -> Vec<Path> {
        Path::all()
    }

    fn data(n: usize) -> (Vec<f32>, Vec<f32>, Vec<f64>, Vec<f64>) {
        let row: Vec<f32> = (0..n).map(|k| ((k * 13) % 17) as f32 / 16.0).collect();
        let row2: Vec<f32> = (0..n).map(|k| ((k * 5) % 11) as f32 / 10.0).collect();
        let f: Vec<f64> = (0..n).map(|k| ((k * 7) % 11) as f64 * 0.3 - 1.5).collect();
        let off: Vec<f64> = (0..n)
            .map(|k| match k % 3 {
                0 => f64::NEG_INFINITY,
                1 => 0.1,
                _ => -0.1,
            })
            .collect();
        (row, row2, f, off)
    }

    #[test]
    fn paths_agree_with_a_plain_scalar_scan() {
        for n in [0, 1, 3, 4, 5, 16, 37, 64, 1001] {
            let (row, row2, f, off) = data(n);
            let off2: Vec<f64> = off.iter().rev().copied().collect();
            for path in paths() {
                let mut f1 = f.clone();
                let got = update_scan(path, &mut f1, &off, &off2, &row, 0.25, &row2, -0.5);
                let mut f2 = f.clone();
                let mut want = (f64::NEG_INFINITY, NONE, f64::NEG_INFINITY);
                for k in 0..n {
                    f2[k] = f2[k] + 0.25 * row[k] as f64 + -0.5 * row2[k] as f64;
                    let u = off[k] - f2[k];
                    if u > want.0 {
                        want = (u, k, want.2);
                    }
                    want.2 = want.2.max(f2[k] + off2[k]);
                }
                assert_eq!(f1, f2, "n={n} {path:?}");
                assert_eq!(got, want, "n={n} {path:?}");
                assert_eq!(scan(&f2, &off, &off2), want);

                // select_low vs a scalar scan with real divisions
                let j = select_low(path, &f, &off, &row, 0.4);
                let mut wo = (f64::INFINITY, NONE);
                for k in 0..n {
                    let gd = 0.4 + (f[k] + off[k]);
                    let q = 2.0 - 2.0 * row[k] as f64;
                    let q = if q > 0.0 { q } else { TAU };
                    if gd > 0.0 && -(gd * gd) / q < wo.0 {
                        wo = (-(gd * gd) / q, k);
                    }
                }
                assert_eq!(j, wo.1, "n={n} {path:?}");
            }
        }
    }

    #[test]
    fn compress_matches_gather() {
        for n in [0usize, 5, 8, 9, 31, 100] {
            let row: Vec<f32> = (0..n).map(|k| k as f32 * 1.5).collect();
            let keep: Vec<bool> = (0..n).map(|k| (k * 7) % 5 < 2).collect();
            let mut mask = vec![0u8; n.div_ceil(8).max(1)];
            for (k, &b) in keep.iter().enumerate() {
                if b {
                    mask[k / 8] |= 1 << (k % 8);
                }
            }
            let on: Vec<u32> = (0..n as u32).filter(|&k| keep[k as usize]).collect();
            let off: Vec<u32> = (0..n as u32).filter(|&k| !keep[k as usize]).collect();
            for path in paths() {
                let mut out = vec![-1.0f32; n + COMPRESS_SLACK];
                compress(path, &row, &on, &mask, false, &mut out);
                assert!(
                    on.iter()
                        .enumerate()
                        .all(|(k, &p)| out[k] == row[p as usize])
                );
                let mut out = vec![-1.0f32; n + COMPRESS_SLACK];
                compress(path, &row, &off, &mask, true, &mut out);
                assert!(
                    off.iter()
                        .enumerate()
                        .all(|(k, &p)| out[k] == row[p as usize])
                );
            }
        }
    }
}
