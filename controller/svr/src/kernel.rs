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
const BLK: usize = 64;
/// Chunk of a row given to one rayon task when a row is split between threads.
const PAR_CHUNK: usize = 4096;

/// Instruction-set level the hot loops were compiled for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Isa {
    Generic,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl Isa {
    pub(crate) fn detect() -> Isa {
        #[cfg(target_arch = "x86_64")]
        {
            if std::env::var_os("REACH_SVR_NO_SIMD").is_some() {
                return Isa::Generic;
            }
            if std::is_x86_feature_detected!("avx512f")
                && std::env::var_os("REACH_SVR_NO_AVX512").is_none()
            {
                return Isa::Avx512;
            }
            if std::is_x86_feature_detected!("avx2") {
                return Isa::Avx2;
            }
        }
        Isa::Generic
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
    /// `‖x_i‖²`, accumulated in the same order as the dot products so that
    /// `‖x_i‖² + ‖x_i‖² − 2 x_i·x_i` is exactly zero.
    norms: Vec<f32>,
    neg_gamma: f32,
    isa: Isa,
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
            .map(|r| {
                let mut acc = 0.0f32;
                for &v in r {
                    acc += v * v;
                }
                acc
            })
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

    /// Writes `K(x_i, x_j)` for `j in j0..j0 + out.len()` into `out`.
    fn row_part(&self, i: usize, j0: usize, out: &mut [f32]) {
        assert!(i < self.n && j0 + out.len() <= self.n);
        match self.isa {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `Isa::Avx512` is only chosen after `is_x86_feature_detected!("avx512f")`.
            Isa::Avx512 => unsafe { row_avx512(self, i, j0, out) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `Isa::Avx2` is only chosen after `is_x86_feature_detected!("avx2")`.
            Isa::Avx2 => unsafe { row_avx2(self, i, j0, out) },
            Isa::Generic => row_impl(self, i, j0, out),
        }
    }

    /// Writes the full row `i` (length `n`) into `out`; `parallel` splits it
    /// into fixed chunks over the rayon pool (same values either way).
    pub(crate) fn row(&self, i: usize, out: &mut [f32], parallel: bool) {
        assert_eq!(out.len(), self.n);
        if parallel && self.n >= 2 * PAR_CHUNK {
            out.par_chunks_mut(PAR_CHUNK)
                .enumerate()
                .for_each(|(c, o)| self.row_part(i, c * PAR_CHUNK, o));
        } else {
            self.row_part(i, 0, out);
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn row_avx2(kd: &KernelData, i: usize, j0: usize, out: &mut [f32]) {
    row_impl(kd, i, j0, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn row_avx512(kd: &KernelData, i: usize, j0: usize, out: &mut [f32]) {
    row_impl(kd, i, j0, out)
}

#[inline(always)]
fn row_impl(kd: &KernelData, i: usize, j0: usize, out: &mut [f32]) {
    let (n, d) = (kd.n, kd.d);
    let xi = &kd.rows[i * d..i * d + d];
    let ni = kd.norms[i];
    let ng = kd.neg_gamma;
    for (b, chunk) in out.chunks_mut(BLK).enumerate() {
        let s = j0 + b * BLK;
        let len = chunk.len();
        let mut acc = [0.0f32; BLK];
        let acc = &mut acc[..len];
        for (k, &a) in xi.iter().enumerate() {
            let col = &kd.cols[k * n + s..k * n + s + len];
            for (ac, &c) in acc.iter_mut().zip(col) {
                *ac += a * c;
            }
        }
        let nj = &kd.norms[s..s + len];
        for ((o, &ac), &nj) in chunk.iter_mut().zip(acc.iter()).zip(nj) {
            let dist = ni + nj - 2.0 * ac;
            let dist = if dist > 0.0 { dist } else { 0.0 };
            *o = exp_neg(ng * dist);
        }
    }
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
    let x = if x < -87.0 { -87.0 } else { x };
    let t = x * LOG2E + MAGIC;
    let k = t - MAGIC;
    let ki = (t.to_bits() as i32).wrapping_sub(0x4B40_0000);
    let r = x - k * LN2_HI;
    let r = r - k * LN2_LO;
    let r2 = r * r;
    let p = 1.987_569_1e-4_f32;
    let p = p * r + 1.398_199_9e-3;
    let p = p * r + 8.333_452e-3;
    let p = p * r + 4.166_579_6e-2;
    let p = p * r + 1.666_666_5e-1;
    let p = p * r + 0.5;
    let e = p * r2 + r + 1.0;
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
