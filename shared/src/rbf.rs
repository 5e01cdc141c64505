//! The RBF network of SPEC §3 (eq. 9) and its on-line EBP update (SPEC §4, eqs. 10–14).
//!
//! ```text
//! f(x) = Σ_i w_i exp(−γ ‖x − c_i‖²) + b
//! ```
//!
//! on normalised data: x_n = (x − input_mean) / input_scale, τ = output_mean + output_scale ⊙ f(x_n).
//!
//! Layout: centers and weights are stored dimension-major (structure of arrays, `centers[d * n + i]`)
//! so that the per-center loops run over contiguous memory and vectorise. All buffers are sized
//! when the network is built; `predict` and `ebp_step` allocate nothing.
//!
//! Kernels: `forward_normalised` and `ebp_step` run fused, blocked loops vectorised for the CPU
//! (AVX-512 or AVX2+FMA chosen at run time, else portable), with exactly rounded FMAs and fixed
//! 8-lane reductions, so every variant gives the same bits; `forward_plain` and
//! `ebp_step_plain` are the first versions, kept as the benchmark baseline
//! (`cargo bench -p reach-shared --bench rbf`, docs/bench.md).

use alloc::vec;
use alloc::vec::Vec;

/// Input dimension: q (3), q̇ (3), r − r_d (3), C (1).
pub const DIM: usize = 10;
/// Output dimension: τ (3).
pub const OUT: usize = 3;

/// The frame the network sees the tip error in (model metadata `input_frame`).
///
/// The arm is symmetric about its yaw axis (world z: SPEC §1 puts gravity along it and joint 1
/// on it), and so is the teacher: turn a state by φ about the axis (q1 + φ, r − r_d turned by φ)
/// and its torque does not change. In the world frame ([`InputFrame::World`], SPEC §3 as
/// written) a Gaussian network has to learn that symmetry from data, tiling q1 and the error's
/// direction together; near the yaw axis, where q1 turns fastest, its data run thin and most of
/// its misses are (docs/learning.md, "Where the misses are"). [`InputFrame::Arm`] builds the
/// symmetry in: before normalising, the error is turned by −q1 into the frame of the arm's
/// vertical plane and q1 is dropped (set to 0, a constant column), so every yaw angle shares the
/// same centers. The network still takes SPEC §3's x; only the file's metadata says which frame
/// its centers live in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum InputFrame {
    /// x as SPEC §3 gives it (format version 1).
    #[default]
    World,
    /// [0, q2, q3, q̇, Rz(−q1)(r − r_d), C] (format version 2, `input_frame = "arm"`).
    Arm,
}

impl InputFrame {
    /// Every frame, in the order the CLI and the errors list them.
    pub const ALL: [InputFrame; 2] = [InputFrame::World, InputFrame::Arm];

    /// The metadata value.
    pub fn name(self) -> &'static str {
        match self {
            InputFrame::World => "world",
            InputFrame::Arm => "arm",
        }
    }

    /// Parses the metadata value.
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|f| f.name() == s)
    }

    /// x (SPEC §3) in this frame; `World` returns it unchanged (the same bits).
    #[inline]
    pub fn apply(self, x: &[f64; DIM]) -> [f64; DIM] {
        match self {
            InputFrame::World => *x,
            InputFrame::Arm => {
                let (s, c) = libm::sincos(x[0]);
                let mut a = *x;
                a[0] = 0.0;
                a[6] = c * x[6] + s * x[7];
                a[7] = -s * x[6] + c * x[7];
                a
            }
        }
    }
}

/// Fused multiply-add, exactly rounded on every platform: the FMA instruction where the kernels
/// are compiled for it, else the (correctly rounded) library `fma`. So the kernels below give the
/// same bits with or without hardware FMA, with or without std.
#[inline(always)]
fn fma(a: f64, b: f64, c: f64) -> f64 {
    #[cfg(feature = "std")]
    {
        a.mul_add(b, c)
    }
    #[cfg(not(feature = "std"))]
    {
        libm::fma(a, b, c)
    }
}

/// exp(x) for x ≤ 0, vectorisable: x = k ln 2 + r with |r| ≤ ln2/2, a degree-11 Taylor polynomial
/// for e^r (relative error below 1e-14) in FMA Horner form, and 2^k built from the exponent bits
/// with integer operations only (no float→int conversion, so AVX2 vectorises it). Arguments below
/// −700 return exp(−700) ≈ 1e-304 (zero for every purpose here). Written by hand because no crate
/// offers a branch-free f64 exp that the compiler vectorises inside our loop.
#[inline(always)]
pub fn exp_neg(x: f64) -> f64 {
    const LOG2E: f64 = core::f64::consts::LOG2_E;
    const LN2_HI: f64 = 6.931_471_803_691_238e-1;
    const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
    // 1.5 · 2^52: adding it rounds to the nearest integer in the low mantissa bits.
    const SHIFTER: f64 = 6_755_399_441_055_744.0;
    let x = x.clamp(-700.0, 0.0);
    let t = fma(x, LOG2E, SHIFTER);
    let kf = t - SHIFTER;
    // k = round(x log2 e) as an integer: the low mantissa bits of t (two's complement).
    let k = t.to_bits().wrapping_sub(SHIFTER.to_bits());
    let r = fma(-kf, LN2_HI, x);
    let r = fma(-kf, LN2_LO, r);
    let mut p = 1.0 / 39_916_800.0;
    p = fma(p, r, 1.0 / 3_628_800.0);
    p = fma(p, r, 1.0 / 362_880.0);
    p = fma(p, r, 1.0 / 40_320.0);
    p = fma(p, r, 1.0 / 5_040.0);
    p = fma(p, r, 1.0 / 720.0);
    p = fma(p, r, 1.0 / 120.0);
    p = fma(p, r, 1.0 / 24.0);
    p = fma(p, r, 1.0 / 6.0);
    p = fma(p, r, 0.5);
    p = fma(p, r, 1.0);
    p = fma(p, r, 1.0);
    let scale = f64::from_bits(k.wrapping_add(1023) << 52);
    p * scale
}

/// The plain exp of the first version (no FMA, float→int conversion), kept for
/// [`RbfNetwork::forward_plain`], the baseline of the kernel benchmarks.
#[inline(always)]
fn exp_neg_plain(x: f64) -> f64 {
    const LOG2E: f64 = core::f64::consts::LOG2_E;
    const LN2_HI: f64 = 6.931_471_803_691_238e-1;
    const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
    const SHIFTER: f64 = 6_755_399_441_055_744.0;
    let x = x.clamp(-700.0, 0.0);
    let kf = (x * LOG2E + SHIFTER) - SHIFTER;
    let r = (x - kf * LN2_HI) - kf * LN2_LO;
    let mut p = 1.0 / 39_916_800.0;
    p = p * r + 1.0 / 3_628_800.0;
    p = p * r + 1.0 / 362_880.0;
    p = p * r + 1.0 / 40_320.0;
    p = p * r + 1.0 / 5_040.0;
    p = p * r + 1.0 / 720.0;
    p = p * r + 1.0 / 120.0;
    p = p * r + 1.0 / 24.0;
    p = p * r + 1.0 / 6.0;
    p = p * r + 0.5;
    p = p * r + 1.0;
    p = p * r + 1.0;
    let bits = ((kf as i64 + 1023) as u64) << 52;
    p * f64::from_bits(bits)
}

/// `pub fn $name(args) -> ret` that runs the `#[inline(always)]` kernel `$inner(args)` compiled
/// for AVX-512F, for AVX2+FMA or portable, chosen per call by the cached CPU feature test; the
/// kernels' lanes do the same exactly rounded operations whatever the vector width, so every
/// variant gives the same bits.
macro_rules! isa_dispatch {
    ($(#[$m:meta])* pub fn $name:ident => $inner:ident ( $($a:ident : $t:ty),* ) -> $ret:ty) => {
        $(#[$m])*
        pub fn $name($($a: $t),*) -> $ret {
            #[cfg(all(feature = "std", target_arch = "x86_64"))]
            {
                #[target_feature(enable = "avx512f")]
                fn avx512($($a: $t),*) -> $ret {
                    $inner($($a),*)
                }
                #[target_feature(enable = "avx2,fma")]
                fn avx2($($a: $t),*) -> $ret {
                    $inner($($a),*)
                }
                if std::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU supports AVX-512F (checked just above).
                    return unsafe { avx512($($a),*) };
                }
                if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                    // SAFETY: the CPU supports AVX2 and FMA (checked just above).
                    return unsafe { avx2($($a),*) };
                }
            }
            $inner($($a),*)
        }
    };
}

/// Pairwise sum of a kernel's `N` partial sums (`N` a power of two), in a fixed order.
#[inline(always)]
fn tree<const N: usize>(a: &[f64; N]) -> f64 {
    let mut v = *a;
    let mut w = N;
    while w > 1 {
        w /= 2;
        for i in 0..w {
            v[i] = v[2 * i] + v[2 * i + 1];
        }
    }
    v[0]
}

/// The fused kernels: blocks of [`LANES`] centers, distance + exp + output in one pass, written
/// as fixed-width lane loops the compiler vectorises, compiled once per instruction set
/// (AVX-512, AVX2+FMA, portable) and chosen at run time. Every lane does the same exactly-rounded
/// operations in the same order and the reductions always run over [`LANES`] partial sums in a
/// fixed tree, so all variants give the same bits.
mod kernel {
    use super::{DIM, OUT, exp_neg, fma, tree};

    /// Centers per block (and partial sums per reduction).
    pub const LANES: usize = 8;

    const _: () = assert!(DIM.is_multiple_of(2) && LANES.is_power_of_two());

    /// Centers i0 .. i0+W of the forward pass; partial sums into lanes lane0 .. lane0+W.
    #[inline(always)]
    #[allow(clippy::needless_range_loop, clippy::too_many_arguments)]
    fn forward_block<const W: usize>(
        i0: usize,
        lane0: usize,
        n: usize,
        centers: &[f64],
        weights: &[f64],
        gamma: f64,
        xn: &[f64; DIM],
        dist: &mut [f64],
        phi: &mut [f64],
        acc: &mut [[f64; LANES]; OUT],
    ) {
        // Squared distance in two chains (even and odd dimensions), for latency.
        let (mut a, mut b) = ([0.0f64; W], [0.0f64; W]);
        for d in (0..DIM).step_by(2) {
            let ce = &centers[d * n + i0..d * n + i0 + W];
            let co = &centers[(d + 1) * n + i0..(d + 1) * n + i0 + W];
            for l in 0..W {
                let u = xn[d] - ce[l];
                a[l] = fma(u, u, a[l]);
                let v = xn[d + 1] - co[l];
                b[l] = fma(v, v, b[l]);
            }
        }
        let mut r2 = [0.0f64; W];
        let mut p = [0.0f64; W];
        for l in 0..W {
            r2[l] = a[l] + b[l];
            p[l] = exp_neg(-gamma * r2[l]);
        }
        dist[i0..i0 + W].copy_from_slice(&r2);
        phi[i0..i0 + W].copy_from_slice(&p);
        for o in 0..OUT {
            let w = &weights[o * n + i0..o * n + i0 + W];
            for l in 0..W {
                acc[o][lane0 + l] = fma(w[l], p[l], acc[o][lane0 + l]);
            }
        }
    }

    /// f(x) − b on normalised `xn`; fills `dist` and `phi`. `centers` is `[DIM][n]`, `weights`
    /// `[OUT][n]`.
    #[inline(always)]
    pub fn forward(
        n: usize,
        centers: &[f64],
        weights: &[f64],
        gamma: f64,
        xn: &[f64; DIM],
        dist: &mut [f64],
        phi: &mut [f64],
    ) -> [f64; OUT] {
        let centers = &centers[..DIM * n];
        let weights = &weights[..OUT * n];
        let (dist, phi) = (&mut dist[..n], &mut phi[..n]);
        let mut acc = [[0.0f64; LANES]; OUT];
        let full = n / LANES * LANES;
        for i0 in (0..full).step_by(LANES) {
            forward_block::<LANES>(i0, 0, n, centers, weights, gamma, xn, dist, phi, &mut acc);
        }
        for i in full..n {
            forward_block::<1>(
                i,
                i - full,
                n,
                centers,
                weights,
                gamma,
                xn,
                dist,
                phi,
                &mut acc,
            );
        }
        core::array::from_fn(|o| tree(&acc[o]))
    }

    /// The per-call constants of [`update`].
    #[derive(Clone, Copy)]
    pub struct Step {
        pub xn: [f64; DIM],
        pub e: [f64; OUT],
        /// η_c · 2γ
        pub wc: f64,
        /// η_w of each output (the gain cap of [`super::EbpRates::max_gain`] applied per joint)
        pub we: [f64; OUT],
        pub lim: f64,
        /// Centers and γ are fixed (their rates are 0): only the weights move, and the γ
        /// gradient is not needed. The same bits as the full update, at a third of the work.
        pub weights_only: bool,
    }

    /// Centers i0 .. i0+W of the update; γ-gradient partial sums into lanes lane0 .. lane0+W.
    #[inline(always)]
    #[allow(clippy::needless_range_loop, clippy::too_many_arguments)]
    fn update_block<const W: usize>(
        i0: usize,
        lane0: usize,
        c: &mut [&mut [f64]; DIM],
        w: &mut [&mut [f64]; OUT],
        dist: &[f64],
        phi: &[f64],
        st: &Step,
        gg: &mut [f64; LANES],
    ) {
        let lim = st.lim;
        let (dist, phi) = (&dist[i0..i0 + W], &phi[i0..i0 + W]);
        let mut step = [0.0f64; W];
        {
            let (w0, w1, w2) = (&w[0][i0..i0 + W], &w[1][i0..i0 + W], &w[2][i0..i0 + W]);
            for l in 0..W {
                let we_i = fma(w2[l], st.e[2], fma(w1[l], st.e[1], w0[l] * st.e[0]));
                let s = we_i * phi[l];
                gg[lane0 + l] = fma(s, dist[l], gg[lane0 + l]);
                step[l] = (st.wc * s).clamp(-lim, lim);
            }
        }
        for d in 0..DIM {
            let cd = &mut c[d][i0..i0 + W];
            let xd = st.xn[d];
            for l in 0..W {
                let ci = cd[l];
                let nc = ci + (step[l] * (xd - ci)).clamp(-lim, lim);
                cd[l] = if step[l] != 0.0 { nc } else { ci };
            }
        }
        for o in 0..OUT {
            let wee = st.we[o] * st.e[o];
            let wo = &mut w[o][i0..i0 + W];
            for l in 0..W {
                wo[l] += (wee * phi[l]).clamp(-lim, lim);
            }
        }
    }

    /// The EBP parameter update of one step (after [`forward`] left `dist` and `phi`): weights
    /// and centers in place (γ gradient and center steps from the weights before the step);
    /// returns Σ_i (Σ_o w_oi e_o) φ_i ‖x − c_i‖².
    #[inline(always)]
    pub fn update(
        n: usize,
        centers: &mut [f64],
        weights: &mut [f64],
        dist: &[f64],
        phi: &[f64],
        st: &Step,
    ) -> f64 {
        if n == 0 {
            return 0.0;
        }
        let mut cs = centers[..DIM * n].chunks_exact_mut(n);
        let mut c: [&mut [f64]; DIM] = core::array::from_fn(|_| cs.next().expect("DIM rows"));
        let mut ws = weights[..OUT * n].chunks_exact_mut(n);
        let mut w: [&mut [f64]; OUT] = core::array::from_fn(|_| ws.next().expect("OUT rows"));
        if st.weights_only {
            for (o, wo) in w.iter_mut().enumerate() {
                let wee = st.we[o] * st.e[o];
                for (wi, &p) in wo.iter_mut().zip(&phi[..n]) {
                    *wi += (wee * p).clamp(-st.lim, st.lim);
                }
            }
            return 0.0;
        }
        let mut gg = [0.0f64; LANES];
        let full = n / LANES * LANES;
        for i0 in (0..full).step_by(LANES) {
            update_block::<LANES>(i0, 0, &mut c, &mut w, dist, phi, st, &mut gg);
        }
        for i in full..n {
            update_block::<1>(i, i - full, &mut c, &mut w, dist, phi, st, &mut gg);
        }
        tree(&gg)
    }

    /// Which variant runs on this machine: "avx512", "avx2+fma" or "portable".
    pub fn variant() -> &'static str {
        #[cfg(all(feature = "std", target_arch = "x86_64"))]
        {
            if std::is_x86_feature_detected!("avx512f") {
                return "avx512";
            }
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                return "avx2+fma";
            }
        }
        "portable"
    }

    isa_dispatch! {
        /// [`forward`] compiled for this CPU (see [`isa_dispatch`]).
        pub fn forward_dispatch => forward(
            n: usize,
            c: &[f64],
            w: &[f64],
            g: f64,
            xn: &[f64; DIM],
            dist: &mut [f64],
            phi: &mut [f64]
        ) -> [f64; OUT]
    }

    isa_dispatch! {
        /// [`update`] compiled for this CPU (see [`isa_dispatch`]).
        pub fn update_dispatch => update(
            n: usize,
            c: &mut [f64],
            w: &mut [f64],
            dist: &[f64],
            phi: &[f64],
            st: &Step
        ) -> f64
    }
}

/// The f32 kernel of [`Precision::F32`]: the same fused pass as [`kernel`] with the distance and
/// the exp in single precision, twice the lanes per vector register and a degree-7 exp, against
/// f64 weights and f64 output sums (the weights are SVR dual coefficients of both signs, large
/// against the output they sum to, so the sums stay in f64). Blocks of [`LANES`] = 16 centers
/// (one AVX-512 register, two AVX2 ones), every lane the same exactly rounded operations, the
/// reductions in a fixed tree: the same bits on every variant, as for the f64 kernel. Written by
/// hand for the reason [`exp_neg`] is.
mod kernel32 {
    use super::{DIM, OUT, fma, tree};

    /// Centers per block (and partial sums per reduction).
    pub const LANES: usize = 16;
    const _: () = assert!(LANES.is_power_of_two());

    #[inline(always)]
    fn fmaf(a: f32, b: f32, c: f32) -> f32 {
        #[cfg(feature = "std")]
        {
            a.mul_add(b, c)
        }
        #[cfg(not(feature = "std"))]
        {
            libm::fmaf(a, b, c)
        }
    }

    /// exp(x) for x ≤ 0 in f32: x = k ln 2 + r (Cody–Waite, |r| ≤ ln2/2), a degree-7 Taylor
    /// polynomial for e^r (truncation below 1e-8 relative) and 2^k from the exponent bits, as in
    /// [`super::exp_neg`]. Arguments below −87 return exp(−87) ≈ 1.6e-38 (the smallest normal
    /// f32 is 1.2e-38).
    #[inline(always)]
    pub fn exp_neg_f32(x: f32) -> f32 {
        const LOG2E: f32 = core::f32::consts::LOG2_E;
        const LN2_HI: f32 = 0.693_359_4;
        const LN2_LO: f32 = -2.121_944_4e-4;
        // 1.5 · 2^23: adding it rounds to the nearest integer in the low mantissa bits.
        const SHIFTER: f32 = 12_582_912.0;
        let x = x.clamp(-87.0, 0.0);
        let t = fmaf(x, LOG2E, SHIFTER);
        let kf = t - SHIFTER;
        let k = t.to_bits().wrapping_sub(SHIFTER.to_bits());
        let r = fmaf(-kf, LN2_HI, x);
        let r = fmaf(-kf, LN2_LO, r);
        let mut p = 1.0 / 5_040.0;
        p = fmaf(p, r, 1.0 / 720.0);
        p = fmaf(p, r, 1.0 / 120.0);
        p = fmaf(p, r, 1.0 / 24.0);
        p = fmaf(p, r, 1.0 / 6.0);
        p = fmaf(p, r, 0.5);
        p = fmaf(p, r, 1.0);
        p = fmaf(p, r, 1.0);
        let scale = f32::from_bits(k.wrapping_add(127) << 23);
        p * scale
    }

    /// Centers i0 .. i0+W; partial sums into lanes lane0 .. lane0+W. Writes φ (as f64) only:
    /// the squared distances serve the full EBP update, which runs on the f64 kernel.
    #[inline(always)]
    #[allow(clippy::needless_range_loop, clippy::too_many_arguments)]
    fn block<const W: usize>(
        i0: usize,
        lane0: usize,
        n: usize,
        centers: &[f32],
        weights: &[f64],
        gamma: f32,
        xn: &[f32; DIM],
        phi: &mut [f64],
        acc: &mut [[f64; LANES]; OUT],
    ) {
        let (mut a, mut b) = ([0.0f32; W], [0.0f32; W]);
        for d in (0..DIM).step_by(2) {
            let ce = &centers[d * n + i0..d * n + i0 + W];
            let co = &centers[(d + 1) * n + i0..(d + 1) * n + i0 + W];
            for l in 0..W {
                let u = xn[d] - ce[l];
                a[l] = fmaf(u, u, a[l]);
                let v = xn[d + 1] - co[l];
                b[l] = fmaf(v, v, b[l]);
            }
        }
        let mut p = [0.0f64; W];
        for l in 0..W {
            p[l] = f64::from(exp_neg_f32(-gamma * (a[l] + b[l])));
        }
        phi[i0..i0 + W].copy_from_slice(&p);
        for o in 0..OUT {
            let w = &weights[o * n + i0..o * n + i0 + W];
            for l in 0..W {
                acc[o][lane0 + l] = fma(w[l], p[l], acc[o][lane0 + l]);
            }
        }
    }

    /// f(x) − b on normalised `xn` with f32 `centers` (`[DIM][n]`) and f64 `weights`
    /// (`[OUT][n]`); fills `phi`.
    #[inline(always)]
    pub fn forward(
        n: usize,
        centers: &[f32],
        weights: &[f64],
        gamma: f32,
        xn: &[f32; DIM],
        phi: &mut [f64],
    ) -> [f64; OUT] {
        let centers = &centers[..DIM * n];
        let weights = &weights[..OUT * n];
        let phi = &mut phi[..n];
        let mut acc = [[0.0f64; LANES]; OUT];
        let full = n / LANES * LANES;
        for i0 in (0..full).step_by(LANES) {
            block::<LANES>(i0, 0, n, centers, weights, gamma, xn, phi, &mut acc);
        }
        for i in full..n {
            block::<1>(i, i - full, n, centers, weights, gamma, xn, phi, &mut acc);
        }
        core::array::from_fn(|o| tree(&acc[o]))
    }

    isa_dispatch! {
        /// [`forward`] compiled for this CPU (see [`isa_dispatch`]).
        pub fn forward_dispatch => forward(
            n: usize,
            c: &[f32],
            w: &[f64],
            g: f32,
            xn: &[f32; DIM],
            phi: &mut [f64]
        ) -> [f64; OUT]
    }
}

pub use kernel::variant as kernel_variant;

/// The yaw output fitted relative to the nominal arm's yaw inertia (model metadata `yaw_scale`,
/// format version 3; a study option, docs/learning.md "The yaw torque over the yaw inertia").
///
/// The network's first output is g, and the yaw torque is τ1 = s(q) · g with
/// s(q) = (max(H11(q), floor) / reference)^power, H11 the yaw entry of the nominal arm's inertia
/// matrix (SPEC §1; it depends on q2 and q3 only). A torque error δτ1 turns the yaw joint by
/// δτ1 / H11, so a fit that spends the same effort on every Nm lets the arm, where it hangs near
/// the axis (H11 ≈ 0.08 kg m² against 2 stretched out), turn with errors many times those of the
/// rest of the workspace; fitting g instead evens that out (power 1: the same yaw acceleration
/// error everywhere; 0.5: half way). `None` is SPEC §3's plain τ = f(x).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct YawScale {
    /// The exponent (0, 2].
    pub power: f64,
    /// H11 is floored at this before the ratio, kg m² (> 0).
    pub floor: f64,
    /// The yaw inertia where s = 1, kg m² (> 0).
    pub reference: f64,
}

impl YawScale {
    /// The shipped study's floor and reference (kg m²): 0.02 (below the 1 % quantile of the
    /// training rows' H11) and 0.5 (between their 10 % and median values, 0.16 and 0.78).
    pub const FLOOR: f64 = 0.02;
    pub const REFERENCE: f64 = 0.5;

    /// The scale with the default floor and reference.
    pub fn with_power(power: f64) -> Self {
        YawScale {
            power,
            floor: Self::FLOOR,
            reference: Self::REFERENCE,
        }
    }

    /// s(q) for the joint angles q2, q3 (allocation-free: a few dozen flops and one pow).
    #[inline]
    pub fn factor(&self, q2: f64, q3: f64) -> f64 {
        let g = crate::arm::Geometry::new(&[0.0, q2, q3]);
        let h11 = crate::arm::Arm::NOMINAL.mass_matrix(&g).x_axis.x;
        libm::pow(h11.max(self.floor) / self.reference, self.power)
    }

    /// Why the values cannot be used, naming the part, or `Ok`.
    pub fn check(&self) -> Result<(), &'static str> {
        if !(self.power > 0.0 && self.power <= 2.0) {
            return Err("power must be in (0, 2]");
        }
        if !(self.floor > 0.0 && self.floor.is_finite()) {
            return Err("floor must be a finite value > 0 (kg m²)");
        }
        if !(self.reference > 0.0 && self.reference.is_finite()) {
            return Err("reference must be a finite value > 0 (kg m²)");
        }
        Ok(())
    }
}

/// Learning rates of the EBP update, per parameter group, on normalised data.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EbpRates {
    pub weights: f64,
    pub bias: f64,
    pub centers: f64,
    pub gamma: f64,
    /// Largest change of any single parameter in one step (a guard rail).
    pub max_step: f64,
    /// The normalised output error is clamped to ±this before the update (a Huber-like loss):
    /// a sample far from the network's prediction moves it no more than one this far off.
    pub max_error: f64,
    /// Normalised LMS for the weights: `Some(δ)` divides the weight rate by δ + Σᵢ φᵢ², so one
    /// step changes the output at x by about `weights` × e wherever x lies. Plain gradient
    /// descent (`None`) moves the output by `weights` × Σφ² × e instead, and Σφ² ranges from 0
    /// between the training data to thousands where they crowd (at rest on the target): a rate
    /// small enough to be stable at rest barely learns elsewhere.
    pub nlms_delta: Option<f64>,
    /// Largest loop gain of the weight update: the weight rate is cut to `max_gain / Σᵢ φᵢ²`
    /// wherever `weights × Σφ²` would exceed it (inf = no cap). One step moves the output at x
    /// by the rate × Σφ² × e, and the torque it changes comes back two samples later through
    /// the measured acceleration (input reassignment): at rest on the target, where Σφ² is in
    /// the thousands, too large a gain makes that loop ring at a fifth of the sample rate
    /// (docs/adaptation.md, "Chatter at rest"). One cap per output (joint): the loop's plant
    /// factor is each joint's, and the yaw joint, with the least inertia, is the one that rang.
    pub max_gain: [f64; OUT],
}

impl EbpRates {
    /// One η for every group, as in the paper.
    pub fn uniform(eta: f64) -> Self {
        EbpRates {
            weights: eta,
            bias: eta,
            centers: eta,
            gamma: eta,
            max_step: 0.05,
            max_error: f64::INFINITY,
            nlms_delta: None,
            max_gain: [f64::INFINITY; OUT],
        }
    }
}

/// The arithmetic of the forward pass ([`RbfNetwork::set_precision`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Precision {
    /// f64 throughout: the default, and the arithmetic of every documented figure.
    #[default]
    F64,
    /// Distances and exp in f32 (module `kernel32`) against the f64 weights and f64 output
    /// sums: cheaper on CPUs with narrow vectors (docs/bench.md); each output within about 1e-6
    /// of Σᵢ |wᵢ| φᵢ of F64's (the shipped model's torques within 6.6e-3 Nm along Fig. 3's moves,
    /// `tests/tests/precision.rs`). The centers are mirrored in f32; an EBP step that moves
    /// centers or γ runs the f64 kernel and refreshes the mirror.
    F32,
}

impl Precision {
    /// Every precision, in the order the CLI and the errors list them.
    pub const ALL: [Precision; 2] = [Precision::F64, Precision::F32];

    /// The CLI and JSON name.
    pub fn name(self) -> &'static str {
        match self {
            Precision::F64 => "f64",
            Precision::F32 => "f32",
        }
    }

    /// Parses the CLI name.
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == s)
    }
}

/// An EBP step that was not applied, and why.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EbpError {
    /// The sample or the prediction had a NaN or Inf.
    NotFinite,
}

/// The network with its normalisation, plus scratch space for allocation-free inference.
#[derive(Debug, Clone)]
pub struct RbfNetwork {
    n: usize,
    /// centers[d * n + i]
    centers: Vec<f64>,
    /// weights[o * n + i]
    weights: Vec<f64>,
    pub bias: [f64; OUT],
    pub gamma: f64,
    pub input_mean: [f64; DIM],
    pub input_scale: [f64; DIM],
    pub output_mean: [f64; OUT],
    pub output_scale: [f64; OUT],
    /// The frame of the tip error the centers live in.
    pub frame: InputFrame,
    /// The yaw output's scale by the yaw inertia (`None`: plain τ1).
    pub yaw_scale: Option<YawScale>,
    /// Scratch: squared distances and kernel values of the last forward pass.
    dist: Vec<f64>,
    phi: Vec<f64>,
    /// The arithmetic of the forward pass.
    precision: Precision,
    /// [`Precision::F32`]: the centers in f32, `centers32[d * n + i]` (empty under F64).
    centers32: Vec<f32>,
}

/// Everything needed to build a network, in the model file's row-major layout.
#[derive(Debug, Clone, PartialEq)]
pub struct RbfParams {
    /// [N, 10] row-major.
    pub centers: Vec<f64>,
    /// [N, 3] row-major.
    pub weights: Vec<f64>,
    pub bias: [f64; OUT],
    pub gamma: f64,
    pub input_mean: [f64; DIM],
    pub input_scale: [f64; DIM],
    pub output_mean: [f64; OUT],
    pub output_scale: [f64; OUT],
    /// See [`InputFrame`]; `World` is SPEC §3 as written.
    pub frame: InputFrame,
    /// See [`YawScale`]; `None` is SPEC §3 as written.
    pub yaw_scale: Option<YawScale>,
}

impl RbfNetwork {
    /// Builds the network; `p.centers.len()` must be `N * 10` and `p.weights.len()` `N * 3`.
    pub fn new(p: &RbfParams) -> Self {
        let n = p.weights.len() / OUT;
        assert_eq!(p.centers.len(), n * DIM, "centers must be N x 10");
        assert_eq!(p.weights.len(), n * OUT, "weights must be N x 3");
        let mut centers = vec![0.0; n * DIM];
        let mut weights = vec![0.0; n * OUT];
        for i in 0..n {
            for d in 0..DIM {
                centers[d * n + i] = p.centers[i * DIM + d];
            }
            for o in 0..OUT {
                weights[o * n + i] = p.weights[i * OUT + o];
            }
        }
        RbfNetwork {
            n,
            centers,
            weights,
            bias: p.bias,
            gamma: p.gamma,
            input_mean: p.input_mean,
            input_scale: p.input_scale,
            output_mean: p.output_mean,
            output_scale: p.output_scale,
            frame: p.frame,
            yaw_scale: p.yaw_scale,
            dist: vec![0.0; n],
            phi: vec![0.0; n],
            precision: Precision::F64,
            centers32: Vec::new(),
        }
    }

    /// Chooses the arithmetic of the forward pass (and so of `predict` and `ebp_step`). Call it
    /// at setup: F32 allocates the f32 mirror of the centers here, F64 frees it.
    pub fn set_precision(&mut self, p: Precision) {
        self.precision = p;
        match p {
            Precision::F64 => self.centers32 = Vec::new(),
            Precision::F32 => {
                self.centers32 = vec![0.0; self.centers.len()];
                self.refresh_centers32();
            }
        }
    }

    /// [`RbfNetwork::set_precision`] as a builder step: `model.network().with_precision(p)`.
    pub fn with_precision(mut self, p: Precision) -> Self {
        self.set_precision(p);
        self
    }

    /// The arithmetic of the forward pass.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// Rounds the centers into their f32 mirror (allocation-free; a no-op under F64).
    fn refresh_centers32(&mut self) {
        for (c32, &c) in self.centers32.iter_mut().zip(&self.centers) {
            *c32 = c as f32;
        }
    }

    /// Back to the file layout.
    pub fn params(&self) -> RbfParams {
        let n = self.n;
        let mut centers = vec![0.0; n * DIM];
        let mut weights = vec![0.0; n * OUT];
        for i in 0..n {
            for d in 0..DIM {
                centers[i * DIM + d] = self.centers[d * n + i];
            }
            for o in 0..OUT {
                weights[i * OUT + o] = self.weights[o * n + i];
            }
        }
        RbfParams {
            centers,
            weights,
            bias: self.bias,
            gamma: self.gamma,
            input_mean: self.input_mean,
            input_scale: self.input_scale,
            output_mean: self.output_mean,
            output_scale: self.output_scale,
            frame: self.frame,
            yaw_scale: self.yaw_scale,
        }
    }

    /// Number of centers N.
    pub fn len(&self) -> usize {
        self.n
    }

    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Overwrites the parameters with those of `other` (same N), allocation-free: the reset to
    /// the trained model.
    pub fn copy_from(&mut self, other: &RbfNetwork) {
        assert_eq!(self.n, other.n);
        self.centers.copy_from_slice(&other.centers);
        self.weights.copy_from_slice(&other.weights);
        self.bias = other.bias;
        self.gamma = other.gamma;
        self.refresh_centers32();
    }

    /// x (SPEC §3, world frame) turned into the network's [`InputFrame`] and normalised.
    #[inline]
    pub fn normalise_input(&self, x: &[f64; DIM]) -> [f64; DIM] {
        let x = &self.frame.apply(x);
        let mut xn = [0.0; DIM];
        for d in 0..DIM {
            xn[d] = (x[d] - self.input_mean[d]) / self.input_scale[d];
        }
        xn
    }

    #[inline]
    pub fn normalise_output(&self, y: &[f64; OUT]) -> [f64; OUT] {
        let mut yn = [0.0; OUT];
        for o in 0..OUT {
            yn[o] = (y[o] - self.output_mean[o]) / self.output_scale[o];
        }
        yn
    }

    #[inline]
    pub fn denormalise_output(&self, f: &[f64; OUT]) -> [f64; OUT] {
        let mut y = [0.0; OUT];
        for o in 0..OUT {
            y[o] = self.output_mean[o] + self.output_scale[o] * f[o];
        }
        y
    }

    /// The forward pass on normalised input; leaves ‖x − c_i‖² and φ_i in the scratch buffers.
    /// One fused pass over the centers in blocks (see `kernel`), vectorised for the CPU it runs
    /// on; the same bits on every CPU.
    pub fn forward_normalised(&mut self, xn: &[f64; DIM]) -> [f64; OUT] {
        if self.precision == Precision::F32 {
            return self.forward_f32(xn);
        }
        self.forward_f64(xn)
    }

    /// [`RbfNetwork::forward_normalised`] in f64 (fills `dist` and `phi`).
    fn forward_f64(&mut self, xn: &[f64; DIM]) -> [f64; OUT] {
        let f = kernel::forward_dispatch(
            self.n,
            &self.centers,
            &self.weights,
            self.gamma,
            xn,
            &mut self.dist,
            &mut self.phi,
        );
        core::array::from_fn(|o| self.bias[o] + f[o])
    }

    /// [`RbfNetwork::forward_normalised`] in f32 on the mirror (fills `phi` only).
    fn forward_f32(&mut self, xn: &[f64; DIM]) -> [f64; OUT] {
        let x32 = xn.map(|v| v as f32);
        let f = kernel32::forward_dispatch(
            self.n,
            &self.centers32,
            &self.weights,
            self.gamma as f32,
            &x32,
            &mut self.phi,
        );
        core::array::from_fn(|o| self.bias[o] + f[o])
    }

    /// The first, plain forward pass (three passes over N: distances, exp, outputs; no FMA), kept
    /// as the baseline of the kernel benchmarks (`cargo bench -p reach-shared --bench rbf`). Not
    /// bit-identical to [`RbfNetwork::forward_normalised`] (other rounding and summation order).
    pub fn forward_plain(&mut self, xn: &[f64; DIM]) -> [f64; OUT] {
        let n = self.n;
        let dist = &mut self.dist[..n];
        dist.fill(0.0);
        for (d, &xd) in xn.iter().enumerate() {
            let c = &self.centers[d * n..(d + 1) * n];
            for (acc, &ci) in dist.iter_mut().zip(c) {
                let diff = xd - ci;
                *acc += diff * diff;
            }
        }
        let g = self.gamma;
        let phi = &mut self.phi[..n];
        for (p, &r2) in phi.iter_mut().zip(dist.iter()) {
            *p = exp_neg_plain(-g * r2);
        }
        let mut out = self.bias;
        for (o, out_o) in out.iter_mut().enumerate() {
            let w = &self.weights[o * n..(o + 1) * n];
            // Four partial sums keep the reduction vectorisable without reassociation flags.
            let mut acc = [0.0f64; 4];
            let chunks = n / 4;
            for k in 0..chunks {
                for l in 0..4 {
                    acc[l] += w[4 * k + l] * phi[4 * k + l];
                }
            }
            let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
            for i in 4 * chunks..n {
                s += w[i] * phi[i];
            }
            *out_o += s;
        }
        out
    }

    /// τ for a raw input x (not clipped).
    pub fn predict(&mut self, x: &[f64; DIM]) -> [f64; OUT] {
        let xn = self.normalise_input(x);
        let f = self.forward_normalised(&xn);
        let mut y = self.denormalise_output(&f);
        if let Some(s) = self.yaw_scale {
            y[0] *= s.factor(x[1], x[2]);
        }
        y
    }

    /// A raw torque target y at the raw input x in the units of the network's outputs: y
    /// itself, or with τ1 divided by the [`YawScale`] factor. What `fit` trains on and what an
    /// EBP step moves the network towards.
    #[inline]
    pub fn output_target(&self, x: &[f64; DIM], y: &[f64; OUT]) -> [f64; OUT] {
        let mut t = *y;
        if let Some(s) = self.yaw_scale {
            t[0] /= s.factor(x[1], x[2]);
        }
        t
    }

    /// The EBP error of a forward pass `f` at `xn` towards raw `y`: (raw, clamped to
    /// ±`rates.max_error`), or an error on a NaN/Inf. Shared by the fused and the plain step.
    #[inline]
    fn ebp_error(
        &self,
        xn: &[f64; DIM],
        y: &[f64; OUT],
        f: &[f64; OUT],
        rates: &EbpRates,
    ) -> Result<([f64; OUT], [f64; OUT]), EbpError> {
        let yn = self.normalise_output(y);
        let mut e = [0.0; OUT];
        for o in 0..OUT {
            e[o] = yn[o] - f[o];
        }
        if !(e.iter().all(|v| v.is_finite()) && xn.iter().all(|v| v.is_finite())) {
            return Err(EbpError::NotFinite);
        }
        let me = rates.max_error;
        Ok((e, e.map(|v| v.clamp(-me, me))))
    }

    /// The weight rate of this step per output: `rates.weights`, divided by δ + Σφ² under NLMS,
    /// and cut to `rates.max_gain[o] / Σφ²` where it would move output o by more than that (φ of
    /// the forward pass just run). Σφ² costs one more pass over the centers, and only when it
    /// is needed.
    fn weight_rate(&self, rates: &EbpRates) -> [f64; OUT] {
        if rates.nlms_delta.is_none() && rates.max_gain.iter().all(|g| !g.is_finite()) {
            return [rates.weights; OUT];
        }
        let s2 = self.sum_phi_squared();
        let w = match rates.nlms_delta {
            None => rates.weights,
            Some(delta) => rates.weights / (delta + s2),
        };
        rates
            .max_gain
            .map(|cap| if w * s2 > cap { cap / s2 } else { w })
    }

    /// Σᵢ φᵢ² of the forward pass just run. Four partial sums keep it vectorisable without
    /// reassociation flags (the same bits on every CPU).
    fn sum_phi_squared(&self) -> f64 {
        let phi = &self.phi[..self.n];
        let mut acc = [0.0f64; 4];
        let mut chunks = phi.chunks_exact(4);
        for c in &mut chunks {
            for l in 0..4 {
                acc[l] += c[l] * c[l];
            }
        }
        let tail: f64 = chunks.remainder().iter().map(|p| p * p).sum();
        (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
    }

    /// The bias and γ part of an EBP step, after the per-center update returned the γ gradient.
    #[inline]
    fn ebp_bias_gamma(&mut self, e: &[f64; OUT], gamma_grad: f64, rates: &EbpRates) {
        let (lim, g) = (rates.max_step, self.gamma);
        for (b, &eo) in self.bias.iter_mut().zip(e) {
            *b += (rates.bias * eo).clamp(-lim, lim);
        }
        let dg = (rates.gamma * gamma_grad).clamp(-lim * g, lim * g);
        self.gamma = (g - dg).max(1e-6);
    }

    /// One EBP step (SPEC §4) towards the raw pair (x, y): gradient descent on ½‖y_n − f(x_n)‖²
    /// (y_n: y in the network's units, [`RbfNetwork::output_target`], normalised) for w, b, c_i and γ, every change clamped to `rates.max_step`. Returns the normalised
    /// error before the step. On a NaN/Inf anywhere nothing is changed.
    pub fn ebp_step(
        &mut self,
        x: &[f64; DIM],
        y: &[f64; OUT],
        rates: &EbpRates,
    ) -> Result<[f64; OUT], EbpError> {
        let xn = self.normalise_input(x);
        let y = &self.output_target(x, y);
        let weights_only = rates.centers == 0.0 && rates.gamma == 0.0;
        // The full update needs the squared distances, which only the f64 kernel leaves.
        let f = if weights_only {
            self.forward_normalised(&xn)
        } else {
            self.forward_f64(&xn)
        };
        let (e_raw, e) = self.ebp_error(&xn, y, &f, rates)?;
        let lim = rates.max_step;
        let g = self.gamma;
        let we = self.weight_rate(rates);
        // γ gradient and center updates use the weights before this step's change.
        let gamma_grad = kernel::update_dispatch(
            self.n,
            &mut self.centers,
            &mut self.weights,
            &self.dist,
            &self.phi,
            &kernel::Step {
                xn,
                e,
                wc: rates.centers * 2.0 * g,
                we,
                lim,
                weights_only,
            },
        );
        self.ebp_bias_gamma(&e, gamma_grad, rates);
        if !weights_only {
            self.refresh_centers32();
        }
        Ok(e_raw)
    }

    /// [`RbfNetwork::ebp_step`] as first written (on [`RbfNetwork::forward_plain`], one center
    /// after the other), kept as the baseline of the kernel benchmarks.
    pub fn ebp_step_plain(
        &mut self,
        x: &[f64; DIM],
        y: &[f64; OUT],
        rates: &EbpRates,
    ) -> Result<[f64; OUT], EbpError> {
        let xn = self.normalise_input(x);
        let y = &self.output_target(x, y);
        let f = self.forward_plain(&xn);
        let (e_raw, e) = self.ebp_error(&xn, y, &f, rates)?;
        let n = self.n;
        let lim = rates.max_step;
        let g = self.gamma;
        // γ gradient and center updates use the weights before this step's change.
        let mut gamma_grad = 0.0;
        let (wc, we) = (rates.centers * 2.0 * g, self.weight_rate(rates));
        {
            let (w0, rest) = self.weights.split_at_mut(n);
            let (w1, w2) = rest.split_at_mut(n);
            let phi = &self.phi[..n];
            let dist = &self.dist[..n];
            for i in 0..n {
                let we_i = w0[i] * e[0] + w1[i] * e[1] + w2[i] * e[2];
                let s = we_i * phi[i];
                gamma_grad += s * dist[i];
                let step_c = (wc * s).clamp(-lim, lim);
                if step_c != 0.0 {
                    for (d, &xd) in xn.iter().enumerate() {
                        let c = &mut self.centers[d * n + i];
                        *c += (step_c * (xd - *c)).clamp(-lim, lim);
                    }
                }
                w0[i] += (we[0] * e[0] * phi[i]).clamp(-lim, lim);
                w1[i] += (we[1] * e[1] * phi[i]).clamp(-lim, lim);
                w2[i] += (we[2] * e[2] * phi[i]).clamp(-lim, lim);
            }
        }
        self.ebp_bias_gamma(&e, gamma_grad, rates);
        Ok(e_raw)
    }

    /// True when every parameter is finite.
    pub fn is_finite(&self) -> bool {
        self.gamma.is_finite()
            && self.bias.iter().all(|v| v.is_finite())
            && self.weights.iter().all(|v| v.is_finite())
            && self.centers.iter().all(|v| v.is_finite())
    }

    /// Floating-point operations of one forward pass (an FMA counts 2; clamps and comparisons
    /// are not counted), for the benchmarks' FLOP figures.
    pub fn forward_flops(&self) -> u64 {
        // Per center: distance 3 per dimension (sub, mul, add); −γ r² 1; exp 32 (range
        // reduction 7, Horner 12 FMAs, scale 1); output 2 per output.
        (self.n as u64) * (3 * DIM as u64 + 1 + 32 + 2 * OUT as u64)
    }

    /// FLOPs of one EBP step: a forward pass plus the updates.
    pub fn ebp_flops(&self) -> u64 {
        // Per center: Σ_o w_o e_o 5, s 1, γ gradient 2, center step 1, centers 3 per dimension
        // (sub, mul, add), weights 2 per output (mul, add; w·e_o hoisted).
        self.forward_flops() + (self.n as u64) * (5 + 1 + 2 + 1 + 3 * DIM as u64 + 2 * OUT as u64)
    }

    /// FLOPs of one EBP step with centers and γ fixed: a forward pass plus the weights (2 per
    /// output and center).
    pub fn ebp_weights_flops(&self) -> u64 {
        self.forward_flops() + (self.n as u64) * 2 * OUT as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A seeded synthetic network (no rand dependency in the no_std core).
    fn net(n: usize, seed: u64) -> RbfNetwork {
        let mut x = seed;
        let mut rnd = move || {
            x = x
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            ((x >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        RbfNetwork::new(&RbfParams {
            centers: (0..n * DIM).map(|_| 2.0 * rnd()).collect(),
            weights: (0..n * OUT).map(|_| rnd()).collect(),
            bias: [0.1, -0.2, 0.3],
            gamma: 0.1,
            input_mean: [0.0; DIM],
            input_scale: [1.0; DIM],
            output_mean: [0.0; OUT],
            output_scale: [1.0; OUT],
            frame: Default::default(),
            yaw_scale: None,
        })
    }

    /// x turned by φ about the yaw axis: q1 + φ and the tip error turned by φ.
    fn turned(x: &[f64; DIM], phi: f64) -> [f64; DIM] {
        let (s, c) = libm::sincos(phi);
        let mut t = *x;
        t[0] = x[0] + phi;
        t[6] = c * x[6] - s * x[7];
        t[7] = s * x[6] + c * x[7];
        t
    }

    #[test]
    fn an_arm_frame_network_is_blind_to_the_yaw_and_a_world_one_is_not() {
        let (mut world, mut arm) = (net(200, 3), net(200, 3));
        arm.frame = InputFrame::Arm;
        let x = [0.4, 0.3, -0.9, 0.5, -0.2, 0.7, 0.12, -0.05, 0.08, 0.5];
        // World is the identity, to the bit.
        assert_eq!(
            InputFrame::World.apply(&x).map(f64::to_bits),
            x.map(f64::to_bits)
        );
        let (w0, a0) = (world.predict(&x), arm.predict(&x));
        let mut world_moved = 0.0f64;
        for phi in [-1.3, -0.4, 0.01, 0.7, 2.0] {
            let t = turned(&x, phi);
            let (w, a) = (world.predict(&t), arm.predict(&t));
            for o in 0..OUT {
                assert!(
                    (a[o] - a0[o]).abs() <= 1e-12,
                    "φ {phi}, joint {o}: {} vs {}",
                    a[o],
                    a0[o]
                );
                world_moved = world_moved.max((w[o] - w0[o]).abs());
            }
        }
        assert!(
            world_moved > 1e-3,
            "the world-frame network moved by {world_moved}"
        );
        // The arm frame drops q1 and turns e into the arm's plane: at q1 = 0 it is the identity
        // on e, and at q1 = π/2 the world's +y is the arm's forward x.
        let mut y = [0.0; DIM];
        y[0] = core::f64::consts::FRAC_PI_2;
        y[7] = 0.1;
        let a = InputFrame::Arm.apply(&y);
        assert_eq!(a[0], 0.0);
        assert!((a[6] - 0.1).abs() < 1e-15 && a[7].abs() < 1e-15 && a[8] == 0.0);
    }

    #[test]
    fn exp_neg_is_accurate() {
        assert_eq!(exp_neg(0.0), 1.0);
        let mut x = 0.0;
        while x > -700.0 {
            let (a, b) = (exp_neg(x), libm::exp(x));
            assert!(((a - b) / b).abs() < 1e-14, "x {x}: {a} vs {b}");
            x -= 0.0137;
        }
        assert!(exp_neg(-1e6) < 1e-300 && exp_neg(-1e6) >= 0.0);
    }

    #[test]
    fn fused_forward_and_ebp_match_the_plain_ones() {
        for n in [0usize, 1, 7, 8, 9, 63, 1000, 1003] {
            let (mut a, mut b) = (net(n, 7), net(n, 7));
            let rates = EbpRates::uniform(1e-3);
            for k in 0..20 {
                let x: [f64; DIM] = core::array::from_fn(|d| ((k * 7 + d) as f64 * 0.37).sin());
                let y = [0.5, -0.25, 0.125];
                let (fa, fb) = (a.forward_normalised(&x), b.forward_plain(&x));
                for o in 0..OUT {
                    assert!(
                        (fa[o] - fb[o]).abs() <= 1e-12 * (1.0 + fb[o].abs()),
                        "n {n}: {fa:?} {fb:?}"
                    );
                }
                let ea = a.ebp_step(&x, &y, &rates).unwrap();
                let eb = b.ebp_step_plain(&x, &y, &rates).unwrap();
                for o in 0..OUT {
                    assert!(
                        (ea[o] - eb[o]).abs() <= 1e-10,
                        "n {n} step {k}: {ea:?} {eb:?}"
                    );
                }
            }
            let (pa, pb) = (a.params(), b.params());
            let close = |u: &[f64], v: &[f64]| u.iter().zip(v).all(|(p, q)| (p - q).abs() <= 1e-10);
            assert!(
                close(&pa.centers, &pb.centers) && close(&pa.weights, &pb.weights),
                "n {n}"
            );
            assert!((pa.gamma - pb.gamma).abs() <= 1e-12);
        }
    }

    #[test]
    fn fused_kernels_are_deterministic_and_match_the_portable_variant() {
        let n = 1003;
        let (mut a, mut b) = (net(n, 3), net(n, 3));
        let x: [f64; DIM] = core::array::from_fn(|d| d as f64 * 0.1 - 0.4);
        // The portable kernel (no target features) against whatever the dispatch picked.
        let fa = a.forward_normalised(&x);
        let (mut dist, mut phi) = (vec![0.0; n], vec![0.0; n]);
        let fp = kernel::forward(n, &b.centers, &b.weights, b.gamma, &x, &mut dist, &mut phi);
        for o in 0..OUT {
            assert_eq!(fa[o].to_bits(), (b.bias[o] + fp[o]).to_bits());
        }
        assert_eq!(a.phi, phi);
        let rates = EbpRates::uniform(1e-3);
        for _ in 0..5 {
            a.ebp_step(&x, &[0.1, 0.2, 0.3], &rates).unwrap();
            b.ebp_step(&x, &[0.1, 0.2, 0.3], &rates).unwrap();
        }
        assert_eq!(a.params(), b.params());
    }

    #[test]
    fn exp_neg_f32_is_accurate() {
        assert_eq!(kernel32::exp_neg_f32(0.0), 1.0);
        let mut x = 0.0f32;
        while x > -87.0 {
            let (a, b) = (f64::from(kernel32::exp_neg_f32(x)), libm::exp(f64::from(x)));
            assert!(((a - b) / b).abs() < 3e-7, "x {x}: {a} vs {b}");
            x -= 0.0137;
        }
        let tiny = kernel32::exp_neg_f32(-1e6);
        assert!((0.0..2e-38).contains(&tiny), "{tiny}");
    }

    #[test]
    fn f32_forward_is_close_to_f64_and_the_same_bits_on_every_variant() {
        for n in [0usize, 1, 15, 16, 17, 1003] {
            let (mut a, mut b) = (net(n, 9), net(n, 9));
            b.set_precision(Precision::F32);
            assert_eq!(b.precision(), Precision::F32);
            for k in 0..20 {
                let x: [f64; DIM] = core::array::from_fn(|d| ((k * 5 + d) as f64 * 0.29).sin());
                let (fa, fb) = (a.forward_normalised(&x), b.forward_normalised(&x));
                // The scale of the sum: Σ|w_i| φ_i, what a relative error of φ is relative to.
                let s: [f64; OUT] = core::array::from_fn(|o| {
                    (0..n).map(|i| a.weights[o * n + i].abs() * a.phi[i]).sum()
                });
                for o in 0..OUT {
                    assert!(
                        (fa[o] - fb[o]).abs() <= 1e-6 * (s[o] + 1e-3),
                        "n {n} k {k} o {o}: f64 {} f32 {} (Σ|w|φ {})",
                        fa[o],
                        fb[o],
                        s[o]
                    );
                }
                // The portable kernel against whatever the dispatch picked, to the bit.
                let mut phi = vec![0.0; n];
                let x32 = x.map(|v| v as f32);
                let fp =
                    kernel32::forward(n, &b.centers32, &b.weights, b.gamma as f32, &x32, &mut phi);
                for o in 0..OUT {
                    assert_eq!(fb[o].to_bits(), (b.bias[o] + fp[o]).to_bits());
                }
                assert_eq!(b.phi[..n], phi[..]);
            }
        }
    }

    #[test]
    fn f32_ebp_steps_track_f64_and_full_steps_keep_the_mirror() {
        let n = 1003;
        // Weights only (the service's step): the f32 forward pass, close to F64's.
        let (mut a, mut b) = (net(n, 4), net(n, 4));
        b.set_precision(Precision::F32);
        let mut rates = EbpRates::uniform(1e-3);
        (rates.centers, rates.gamma) = (0.0, 0.0);
        for k in 0..20 {
            let x: [f64; DIM] = core::array::from_fn(|d| ((k * 3 + d) as f64 * 0.41).cos());
            let y = [0.3, -0.1, 0.2];
            let (ea, eb) = (
                a.ebp_step(&x, &y, &rates).unwrap(),
                b.ebp_step(&x, &y, &rates).unwrap(),
            );
            for o in 0..OUT {
                assert!((ea[o] - eb[o]).abs() <= 1e-5, "step {k}: {ea:?} {eb:?}");
            }
        }
        assert_eq!(a.params().centers, b.params().centers);
        // Full steps (centers and γ move) run the f64 kernel: the same bits as F64, and the
        // mirror follows the moved centers.
        let (mut a, mut b) = (net(n, 4), net(n, 4));
        b.set_precision(Precision::F32);
        let rates = EbpRates::uniform(1e-3);
        for k in 0..5 {
            let x: [f64; DIM] = core::array::from_fn(|d| ((k * 3 + d) as f64 * 0.41).cos());
            a.ebp_step(&x, &[0.3, -0.1, 0.2], &rates).unwrap();
            b.ebp_step(&x, &[0.3, -0.1, 0.2], &rates).unwrap();
        }
        assert_eq!(a.params(), b.params());
        assert_ne!(a.params().centers, net(n, 4).params().centers);
        let rounded: Vec<f32> = b.centers.iter().map(|&c| c as f32).collect();
        assert_eq!(b.centers32, rounded);
        // The reset to the trained model refreshes the mirror too.
        b.copy_from(&net(n, 4));
        let rounded: Vec<f32> = b.centers.iter().map(|&c| c as f32).collect();
        assert_eq!(b.centers32, rounded);
        b.set_precision(Precision::F64);
        assert!(b.centers32.is_empty());
    }

    #[test]
    fn weights_only_update_is_the_full_update_with_fixed_centers() {
        for n in [1usize, 9, 1003] {
            let (mut a, mut b) = (net(n, 5), net(n, 5));
            let mut rates = EbpRates::uniform(1e-3);
            rates.centers = 0.0;
            rates.gamma = 0.0;
            for k in 0..10 {
                let x: [f64; DIM] = core::array::from_fn(|d| ((k * 3 + d) as f64 * 0.21).cos());
                let y = [0.3, -0.1, 0.2];
                let ea = a.ebp_step(&x, &y, &rates).unwrap();
                let eb = b.ebp_step_plain(&x, &y, &rates).unwrap();
                for o in 0..OUT {
                    assert!((ea[o] - eb[o]).abs() <= 1e-10, "n {n} step {k}");
                }
            }
            let (pa, pb) = (a.params(), b.params());
            assert_eq!(pa.centers, pb.centers, "centers must not move");
            assert_eq!(pa.gamma, pb.gamma);
            assert!(
                pa.weights
                    .iter()
                    .zip(&pb.weights)
                    .all(|(p, q)| (p - q).abs() <= 1e-10)
            );
            assert_ne!(pa.weights, net(n, 5).params().weights, "weights must move");
        }
    }

    #[test]
    fn nlms_moves_the_output_by_about_the_rate_times_the_error() {
        // Far from every center (φ ≈ 0) and on top of many (Σφ² large) one NLMS step closes
        // about μ·Σφ²/(δ + Σφ²) of the error, never more than μ; plain LMS closes η·Σφ².
        let mu = 0.2;
        for (x0, n) in [(0.0, 1000usize), (3.0, 1000)] {
            let mut a = net(n, 11);
            let mut rates = EbpRates::uniform(mu);
            (rates.bias, rates.centers, rates.gamma) = (0.0, 0.0, 0.0);
            rates.nlms_delta = Some(1.0);
            rates.max_step = f64::INFINITY;
            let x = [x0; DIM];
            let before = a.forward_normalised(&x);
            let y = [before[0] + 0.05, before[1], before[2]];
            a.ebp_step(&x, &y, &rates).unwrap();
            let s2: f64 = a.phi[..n].iter().map(|p| p * p).sum();
            let after = a.forward_normalised(&x);
            let closed = (after[0] - before[0]) / 0.05;
            let want = mu * s2 / (1.0 + s2);
            assert!(closed <= mu * (1.0 + 1e-9), "closed {closed} > μ");
            assert!(
                (closed - want).abs() <= 1e-6 + 0.2 * want,
                "closed {closed}, want {want} (Σφ² {s2})"
            );
        }
    }

    #[test]
    fn gain_cap_limits_the_step_where_centers_crowd_and_only_there() {
        // On top of many centers (Σφ² large) a capped step closes `max_gain` of the error, not
        // η·Σφ²; far from them (η·Σφ² below the cap) the step is plain LMS, bit for bit.
        let (eta, cap) = (1e-2, 0.2);
        for (x0, n, capped) in [(0.0, 1000usize, true), (3.0, 1000, false)] {
            let mut rates = EbpRates::uniform(eta);
            (rates.bias, rates.centers, rates.gamma) = (0.0, 0.0, 0.0);
            rates.max_step = f64::INFINITY;
            let mut plain = net(n, 11);
            let mut a = net(n, 11);
            rates.max_gain = [cap; OUT];
            let x = [x0; DIM];
            let before = a.forward_normalised(&x);
            let s2 = a.sum_phi_squared();
            assert_eq!(capped, eta * s2 > cap, "Σφ² {s2}");
            let y = [before[0] + 0.05, before[1], before[2]];
            a.ebp_step(&x, &y, &rates).unwrap();
            let closed = (a.forward_normalised(&x)[0] - before[0]) / 0.05;
            if capped {
                assert!((closed - cap).abs() <= 1e-9, "closed {closed}, cap {cap}");
            } else {
                rates.max_gain = [f64::INFINITY; OUT];
                plain.ebp_step(&x, &y, &rates).unwrap();
                assert_eq!(a.params(), plain.params());
                assert!((closed - eta * s2).abs() <= 1e-9, "closed {closed}");
            }
        }
    }

    #[test]
    fn gain_cap_is_per_joint() {
        // A cap on output 0 only: output 0 closes the cap's share of its error, outputs 1 and 2
        // the plain η·Σφ², and their weights move exactly as with no cap at all.
        let (eta, cap) = (1e-2, 0.2);
        let mut rates = EbpRates::uniform(eta);
        (rates.bias, rates.centers, rates.gamma) = (0.0, 0.0, 0.0);
        rates.max_step = f64::INFINITY;
        let (mut a, mut plain) = (net(1000, 11), net(1000, 11));
        let x = [0.0; DIM];
        let before = a.forward_normalised(&x);
        let s2 = a.sum_phi_squared();
        assert!(eta * s2 > cap, "Σφ² {s2}");
        let y = before.map(|v| v + 0.05);
        rates.max_gain = [cap, f64::INFINITY, f64::INFINITY];
        a.ebp_step(&x, &y, &rates).unwrap();
        rates.max_gain = [f64::INFINITY; OUT];
        plain.ebp_step(&x, &y, &rates).unwrap();
        let after = a.forward_normalised(&x);
        let closed = |o: usize| (after[o] - before[o]) / 0.05;
        assert!(
            (closed(0) - cap).abs() <= 1e-9,
            "joint 1 closed {}",
            closed(0)
        );
        for o in 1..OUT {
            assert!(
                (closed(o) - eta * s2).abs() <= 1e-9,
                "joint {} closed {}",
                o + 1,
                closed(o)
            );
        }
        // [N, 3] row-major: output o is every third weight from o on.
        let (wa, wp) = (a.params().weights, plain.params().weights);
        let col =
            |w: &[f64], o: usize| -> Vec<f64> { w.iter().skip(o).step_by(OUT).copied().collect() };
        assert_ne!(col(&wa, 0), col(&wp, 0));
        for o in 1..OUT {
            assert_eq!(col(&wa, o), col(&wp, o), "joint {}", o + 1);
        }
    }

    /// H11 of two uniform rods (SPEC §1) by hand: ∫ m/L (horizontal distance)² ds per rod.
    fn h11_rods(q2: f64, q3: f64) -> f64 {
        let (m, l) = (5.0, 0.4);
        let (c2, c23) = (libm::cos(q2), libm::cos(q2 + q3));
        let a = l * c2;
        m * l * l * c2 * c2 / 3.0 + m * (a * a + a * c23 * l + c23 * c23 * l * l / 3.0)
    }

    #[test]
    fn a_yaw_scale_multiplies_the_yaw_output_by_the_inertia_factor_and_ebp_learns_through_it() {
        let s = YawScale::with_power(0.5);
        assert!(s.check().is_ok());
        for bad in [0.0, -1.0, 2.5, f64::NAN] {
            assert!(YawScale::with_power(bad).check().is_err(), "power {bad}");
        }
        // The factor is the nominal arm's H11 (the rods by hand), floored, over the reference.
        for (q2, q3) in [(0.0, 0.0), (1.643, -0.770), (0.6, -1.9), (1.4, 0.3)] {
            let want = libm::pow(h11_rods(q2, q3).max(s.floor) / s.reference, 0.5);
            let got = s.factor(q2, q3);
            assert!(
                (got - want).abs() <= 1e-12 * want,
                "q2 {q2}, q3 {q3}: {got} vs {want}"
            );
        }
        // Stretched out H11 = (1/3 + 7/3) · 5 kg · 0.16 m² = 2.13 kg m²; hanging straight down it is
        // 0 and the floor holds.
        assert!((s.factor(0.0, 0.0) - libm::sqrt(2.0 * 0.8 * 4.0 / 3.0 / 0.5)).abs() < 1e-12);
        assert_eq!(
            s.factor(core::f64::consts::FRAC_PI_2, 0.0),
            libm::sqrt(0.02 / 0.5)
        );
        let (mut plain, mut scaled) = (net(150, 5), net(150, 5));
        scaled.yaw_scale = Some(s);
        assert_eq!(scaled.params().yaw_scale, Some(s));
        let x = [0.4, 1.643, -0.770, 0.5, -0.2, 0.7, 0.12, -0.05, 0.08, 0.5];
        let (p, q) = (plain.predict(&x), scaled.predict(&x));
        let k = s.factor(x[1], x[2]);
        assert!(k < 0.5, "the hanging arm's factor {k}");
        assert_eq!(q[0].to_bits(), (p[0] * k).to_bits());
        assert_eq!(
            [q[1], q[2]].map(f64::to_bits),
            [p[1], p[2]].map(f64::to_bits)
        );
        let t = scaled.output_target(&x, &q);
        assert!((t[0] - p[0]).abs() <= 1e-12 * p[0].abs() && t[1] == p[1] && t[2] == p[2]);
        // EBP towards a yaw torque 0.3 Nm off moves the torque (not the network's own output)
        // there: the error shrinks step by step.
        let y = [q[0] + 0.3, q[1], q[2]];
        let rates = EbpRates::uniform(1e-2);
        let mut last = 0.3;
        for _ in 0..20 {
            scaled.ebp_step(&x, &y, &rates).expect("finite");
            let e = (y[0] - scaled.predict(&x)[0]).abs();
            assert!(e < last, "{e} after {last}");
            last = e;
        }
        assert!(last < 0.2, "{last}");
    }
}
