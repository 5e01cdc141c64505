//! Gaussian kernel rows in `f32`.
//!
//! A row `K(x_i, x_j)` for all `j` is computed as
//! `exp(-γ (‖x_i‖² + ‖x_j‖² − 2 x_i·x_j))`, with the squared norms precomputed
//! and the inputs stored feature-major (`d × n`) so that the dot products of one
//! row against a block of `j`s are straight-line, vectorisable loops. The
//! exponential is a branch-free Cephes-style polynomial (≈1 ulp in `f32`) so the
//! whole row autovectorises; on x86-64 the same code is additionally compiled
//! with AVX2 / AVX-512 enabled and picked at run time.
//!
//! Only IEEE `+ − × max` and bit operations are used (no fused multiply-add,
//! which Rust never introduces implicitly), so the scalar, AVX2 and AVX-512
//! builds produce bit-identical rows: results do not depend on the CPU path or
//! on how a row is split between threads.

use rayon::prelude::*;

/// Block of `j`s whose dot products are accumulated together.
const BLK: usize = 32;
/// Chunk of a row given to one rayon task when a row is split between threads.
const PAR_CHUNK: usize = 4096;

/// Instruction-set level the row kernel was compiled for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Isa {
    Generic,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl Isa {
    /// Best available: AVX-512F (+FMA), AVX2 + FMA, or portable code.
    /// `REACH_SVR_SIMD=portable|avx2` caps it (all give identical rows).
    pub(crate) fn detect() -> Isa {
        #[cfg(target_arch = "x86_64")]
        {
            let cap = std::env::var("REACH_SVR_SIMD").unwrap_or_default();
            let fma = std::is_x86_feature_detected!("fma");
            if cap == "portable" || !fma {
                return Isa::Generic;
            }
            if cap != "avx2" && std::is_x86_feature_detected!("avx512f") {
                return Isa::Avx512;
            }
            if std::is_x86_feature_detected!("avx2") {
                return Isa::Avx2;
            }
        }
        Isa::Generic
    }
}

/// Points to evaluate a row against: point `t` has coordinates
/// `cols[k * stride + t]` (`k < d`) and squared norm `norms[t]`.
#[derive(Clone, Copy)]
pub(crate) struct Cols<'a> {
    pub cols: &'a [f32],
    pub stride: usize,
    pub norms: &'a [f32],
}

impl Cols<'_> {
    /// The same points from `t0` on.
    fn skip(self, t0: usize) -> Self {
        Cols {
            cols: &self.cols[t0..],
            stride: self.stride,
            norms: &self.norms[t0..],
        }
    }
}

/// The training inputs in the layout the row kernel wants.
pub(crate) struct KernelData {
    n: usize,
    d: usize,
    /// Row-major `n × d`.
    rows: Vec<f32>,
    /// Feature-major `d × n`.
    cols: Vec<f32>,
    /// `‖x_i‖²`, accumulated with the same fused multiply-adds in the same
    /// order as the dot products, so `‖x_i‖² + ‖x_i‖² − 2 x_i·x_i` is exactly 0.
    norms: Vec<f32>,
    neg_gamma: f32,
    isa: Isa,
}

/// `Σ_k a[k]·b[k]` as a chain of fused multiply-adds from 0, in order of `k`.
fn dot_fma(a: impl Iterator<Item = f32>, b: impl Iterator<Item = f32>) -> f32 {
    a.zip(b).fold(0.0f32, |acc, (p, q)| p.mul_add(q, acc))
}

impl KernelData {
    pub(crate) fn new(x: &[f64], d: usize, gamma: f64) -> KernelData {
        assert!(d > 0, "input dimension must be positive");
        assert_eq!(x.len() % d, 0, "x.len() must be a multiple of d");
        let n = x.len() / d;
        let rows: Vec<f32> = x.iter().map(|&v| v as f32).collect();
        let mut cols = vec![0.0f32; n * d];
        for i in 0..n {
            for k in 0..d {
                cols[k * n + i] = rows[i * d + k];
            }
        }
        let norms = rows
            .chunks_exact(d)
            .map(|r| dot_fma(r.iter().copied(), r.iter().copied()))
            .collect();
        KernelData {
            n,
            d,
            rows,
            cols,
            norms,
            neg_gamma: -(gamma as f32),
            isa: Isa::detect(),
        }
    }

    pub(crate) fn n(&self) -> usize {
        self.n
    }

    pub(crate) fn d(&self) -> usize {
        self.d
    }

    /// All points, in original order.
    pub(crate) fn all(&self) -> Cols<'_> {
        Cols {
            cols: &self.cols,
            stride: self.n,
            norms: &self.norms,
        }
    }

    /// Point `i` as a column-major copy source: `(coordinates, ‖x_i‖²)`.
    pub(crate) fn point(&self, i: usize) -> (&[f32], f32) {
        (&self.rows[i * self.d..(i + 1) * self.d], self.norms[i])
    }

    /// `out[t] = K(x_i, point t of c)` for `t < out.len()`.
    pub(crate) fn row_against(&self, i: usize, c: Cols<'_>, out: &mut [f32]) {
        let m = out.len();
        assert!(i < self.n);
        assert!(c.norms.len() >= m && (m == 0 || c.cols.len() >= (self.d - 1) * c.stride + m));
        let (xi, ni) = self.point(i);
        let e = Eval {
            xi,
            ni,
            neg_gamma: self.neg_gamma,
            c,
        };
        match self.isa {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `Isa::Avx512` is only chosen after detecting AVX-512F and
            // FMA; the bounds of `c` were asserted above.
            Isa::Avx512 => unsafe { eval_avx512(&e, out) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `Isa::Avx2` is only chosen after detecting AVX2 and FMA;
            // the bounds of `c` were asserted above.
            Isa::Avx2 => unsafe { eval_avx2(&e, out) },
            Isa::Generic => e.tail(out, 0),
        }
    }

    /// Writes the full row `i` (length `n`) into `out`; `parallel` splits it
    /// into fixed chunks over the rayon pool (same values either way).
    pub(crate) fn row(&self, i: usize, out: &mut [f32], parallel: bool) {
        assert_eq!(out.len(), self.n);
        if parallel && self.n >= 2 * PAR_CHUNK {
            out.par_chunks_mut(PAR_CHUNK)
                .enumerate()
                .for_each(|(c, o)| self.row_against(i, self.all().skip(c * PAR_CHUNK), o));
        } else {
            self.row_against(i, self.all(), out);
        }
    }
}

/// One row evaluation: point `x_i` against the points of `c`.
struct Eval<'a> {
    xi: &'a [f32],
    ni: f32,
    neg_gamma: f32,
    c: Cols<'a>,
}

impl Eval<'_> {
    /// Elements `from..` one at a time (the same operations as the SIMD blocks).
    fn tail(&self, out: &mut [f32], from: usize) {
        let c = &self.c;
        for (t, o) in out.iter_mut().enumerate().skip(from) {
            let dot = dot_fma(
                self.xi.iter().copied(),
                (0..self.xi.len()).map(|k| c.cols[k * c.stride + t]),
            );
            *o = finish(self.ni, c.norms[t], dot, self.neg_gamma);
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn eval_avx2(e: &Eval<'_>, out: &mut [f32]) {
    let full = out.len() / BLK * BLK;
    // SAFETY: AVX2 and FMA are enabled here and detected by the caller, which
    // also checked that `e.c` covers `out.len()` points.
    unsafe { x86::rows_avx2(e, &mut out[..full]) };
    e.tail(out, full);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn eval_avx512(e: &Eval<'_>, out: &mut [f32]) {
    let full = out.len() / BLK * BLK;
    // SAFETY: as in `eval_avx2`, with AVX-512F.
    unsafe { x86::rows_avx512(e, &mut out[..full]) };
    e.tail(out, full);
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    //! Explicit SIMD row kernels: blocks of `BLK` (32) points with the dot
    //! products in registers (fused multiply-adds, in order of `k`), then the
    //! same distance/exp operations as [`super::finish`] / [`super::exp_neg`],
    //! lane-wise.
    //!
    //! Contract: `out.len()` is a multiple of `BLK`, `e.c` covers `out.len()`
    //! points, and the named instruction sets are available.

    use super::{BLK, Eval};
    use std::arch::x86_64::*;

    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const MAGIC: f32 = 12_582_912.0;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    const P: [f32; 6] = [
        1.987_569_1e-4,
        1.398_199_9e-3,
        8.333_452e-3,
        4.166_579_6e-2,
        1.666_666_5e-1,
        0.5,
    ];

    macro_rules! row_kernel {
        ($name:ident, $feat:literal, $w:expr, $v:ty, $vi:ty,
         $set1:ident, $zero:ident, $load:ident, $store:ident, $add:ident, $sub:ident, $mul:ident, $fma:ident, $max:ident,
         $cast_i:ident, $cast_f:ident, $sub_i:ident, $add_i:ident, $set1_i:ident, $slli:ident) => {
            #[target_feature(enable = $feat)]
            pub(super) unsafe fn $name(e: &Eval<'_>, out: &mut [f32]) {
                const U: usize = BLK / $w;
                // SAFETY: see the module contract; all offsets stay inside
                // `e.c.cols`, `e.c.norms` and `out`.
                unsafe {
                    let ni = $set1(e.ni);
                    let ng = $set1(e.neg_gamma);
                    let (m2, zero, lo) = ($set1(-2.0), $zero(), $set1(-87.0));
                    let (log2e, magic, ln2_hi, ln2_lo, one) = (
                        $set1(LOG2E),
                        $set1(MAGIC),
                        $set1(LN2_HI),
                        $set1(LN2_LO),
                        $set1(1.0),
                    );
                    let bias_bits = $set1_i(0x4B40_0000);
                    let e127 = $set1_i(127);
                    let cols = e.c.cols.as_ptr();
                    let stride = e.c.stride;
                    let norms = e.c.norms.as_ptr();
                    let mut b = 0;
                    while b < out.len() {
                        let mut acc: [$v; U] = [$zero(); U];
                        for (k, &a) in e.xi.iter().enumerate() {
                            let va = $set1(a);
                            let c = cols.add(k * stride + b);
                            for u in 0..U {
                                acc[u] = $fma(va, $load(c.add(u * $w)), acc[u]);
                            }
                        }
                        for u in 0..U {
                            let nj = $load(norms.add(b + u * $w));
                            let dist = $fma(m2, acc[u], $add(ni, nj));
                            let dist = $max(dist, zero);
                            let x = $max($mul(ng, dist), lo);
                            let t = $fma(x, log2e, magic);
                            let kf = $sub(t, magic);
                            let ki: $vi = $sub_i($cast_i(t), bias_bits);
                            let r = $fma(kf, $sub(zero, ln2_hi), x);
                            let r = $fma(kf, $sub(zero, ln2_lo), r);
                            let r2 = $mul(r, r);
                            let mut p = $set1(P[0]);
                            for &c in &P[1..] {
                                p = $fma(p, r, $set1(c));
                            }
                            let ex = $add($fma(p, r2, r), one);
                            let scale = $cast_f($slli::<23>($add_i(ki, e127)));
                            $store(out.as_mut_ptr().add(b + u * $w), $mul(ex, scale));
                        }
                        b += BLK;
                    }
                }
            }
        };
    }

    row_kernel!(
        rows_avx2,
        "avx2,fma",
        8,
        __m256,
        __m256i,
        _mm256_set1_ps,
        _mm256_setzero_ps,
        _mm256_loadu_ps,
        _mm256_storeu_ps,
        _mm256_add_ps,
        _mm256_sub_ps,
        _mm256_mul_ps,
        _mm256_fmadd_ps,
        _mm256_max_ps,
        _mm256_castps_si256,
        _mm256_castsi256_ps,
        _mm256_sub_epi32,
        _mm256_add_epi32,
        _mm256_set1_epi32,
        _mm256_slli_epi32
    );
    row_kernel!(
        rows_avx512,
        "avx512f,fma",
        16,
        __m512,
        __m512i,
        _mm512_set1_ps,
        _mm512_setzero_ps,
        _mm512_loadu_ps,
        _mm512_storeu_ps,
        _mm512_add_ps,
        _mm512_sub_ps,
        _mm512_mul_ps,
        _mm512_fmadd_ps,
        _mm512_max_ps,
        _mm512_castps_si512,
        _mm512_castsi512_ps,
        _mm512_sub_epi32,
        _mm512_add_epi32,
        _mm512_set1_epi32,
        _mm512_slli_epi32
    );
}

/// `exp(−γ · max(0, ‖x_i‖² + ‖x_j‖² − 2 x_i·x_j))`.
#[inline(always)]
fn finish(ni: f32, nj: f32, dot: f32, neg_gamma: f32) -> f32 {
    let dist = (-2.0f32).mul_add(dot, ni + nj);
    let dist = if dist > 0.0 { dist } else { 0.0 };
    exp_neg(neg_gamma * dist)
}

/// `exp(x)` for `x <= 0` in `f32`, branch-free (Cephes `expf` polynomial,
/// round-to-nearest range reduction by the 1.5·2²³ trick). Arguments below
/// −87 are clamped (result ≈ 1.6e-38 instead of a denormal or zero).
#[inline(always)]
pub(crate) fn exp_neg(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const MAGIC: f32 = 12_582_912.0; // 1.5 * 2^23
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let x = if x > -87.0 { x } else { -87.0 };
    let t = x.mul_add(LOG2E, MAGIC);
    let k = t - MAGIC;
    let ki = (t.to_bits() as i32).wrapping_sub(0x4B40_0000);
    let r = k.mul_add(0.0 - LN2_HI, x);
    let r = k.mul_add(0.0 - LN2_LO, r);
    let r2 = r * r;
    let mut p = 1.987_569_1e-4_f32;
    for c in [
        1.398_199_9e-3,
        8.333_452e-3,
        4.166_579_6e-2,
        1.666_666_5e-1,
        0.5,
    ] {
        p = p.mul_add(r, c);
    }
    let e = p.mul_add(r2, r) + 1.0;
    let scale = f32::from_bits(((ki + 127) as u32) << 23);
    e * scale
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_neg_is_accurate() {
        assert_eq!(exp_neg(0.0), 1.0);
        let mut worst = 0.0f64;
        let mut x = 0.0f32;
        while x > -87.0 {
            let e = exp_neg(x) as f64;
            let r = (x as f64).exp();
            worst = worst.max(((e - r) / r).abs());
            x -= 0.000_37;
        }
        assert!(worst < 3e-7, "worst relative error {worst}");
        assert!(exp_neg(-200.0) > 0.0 && exp_neg(-200.0) < 1e-37);
    }

    #[test]
    fn rows_match_f64_and_all_isas_agree() {
        let (n, d) = (300, 7);
        let mut s = 1u64;
        let x: Vec<f64> = (0..n * d)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 11) as f64 / (1u64 << 53) as f64) * 4.0 - 2.0
            })
            .collect();
        let gamma = 0.3;
        let mut kd = KernelData::new(&x, d, gamma);
        let mut row = vec![0.0f32; n];
        let detected = kd.isa;
        let mut isas = vec![Isa::Generic];
        if detected != Isa::Generic {
            isas.push(detected);
        }
        #[cfg(target_arch = "x86_64")]
        if detected == Isa::Avx512 {
            isas.push(Isa::Avx2);
        }
        let mut reference: Option<Vec<f32>> = None;
        for isa in isas {
            kd.isa = isa;
            let mut all = Vec::new();
            for i in 0..n {
                kd.row(i, &mut row, false);
                assert_eq!(row[i], 1.0);
                for j in 0..n {
                    let d2: f64 = (0..d).map(|k| (x[i * d + k] - x[j * d + k]).powi(2)).sum();
                    let exact = (-gamma * d2).exp();
                    assert!(
                        (row[j] as f64 - exact).abs() < 2e-6,
                        "{i} {j} {} {exact}",
                        row[j]
                    );
                }
                all.extend_from_slice(&row);
            }
            match &reference {
                None => reference = Some(all),
                Some(r) => assert!(r == &all, "ISA {isa:?} differs from generic"),
            }
        }
    }
}
