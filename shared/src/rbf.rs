//! The RBF network of SPEC §3 (eq. 9) and its on-line EBP update (SPEC §4, eqs. 10–14).
//!
//!     f(x) = Σ_i w_i exp(−γ ‖x − c_i‖²) + b
//!
//! on normalised data: x_n = (x − input_mean) / input_scale, τ = output_mean + output_scale ⊙ f(x_n).
//!
//! Layout: centers and weights are stored dimension-major (structure of arrays, `centers[d * n + i]`)
//! so that the per-center loops run over contiguous memory and vectorise. All buffers are sized
//! when the network is built; `predict` and `ebp_step` allocate nothing.

use alloc::vec;
use alloc::vec::Vec;

/// Input dimension: q (3), q̇ (3), r − r_d (3), C (1).
pub const DIM: usize = 10;
/// Output dimension: τ (3).
pub const OUT: usize = 3;

/// exp(x) for x ≤ 0, vectorisable: x = k ln 2 + r with |r| ≤ ln2/2, a degree-11 Taylor polynomial
/// for e^r (relative error below 1e-14), and 2^k built from the exponent bits. Arguments below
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

/// Learning rates of the EBP update, per parameter group, on normalised data.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EbpRates {
    pub weights: f64,
    pub bias: f64,
    pub centers: f64,
    pub gamma: f64,
    /// Largest change of any single parameter in one step (a guard rail).
    pub max_step: f64,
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
        }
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
    /// Scratch: squared distances and kernel values of the last forward pass.
    dist: Vec<f64>,
    phi: Vec<f64>,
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
            dist: vec![0.0; n],
            phi: vec![0.0; n],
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
    }

    #[inline]
    pub fn normalise_input(&self, x: &[f64; DIM]) -> [f64; DIM] {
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
    pub fn forward_normalised(&mut self, xn: &[f64; DIM]) -> [f64; OUT] {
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
            *p = exp_neg(-g * r2);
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
        self.denormalise_output(&f)
    }

    /// One EBP step (SPEC §4) towards the raw pair (x, y): gradient descent on ½‖y_n − f(x_n)‖²
    /// for w, b, c_i and γ, every change clamped to `rates.max_step`. Returns the normalised
    /// error before the step. On a NaN/Inf anywhere nothing is changed.
    pub fn ebp_step(
        &mut self,
        x: &[f64; DIM],
        y: &[f64; OUT],
        rates: &EbpRates,
    ) -> Result<[f64; OUT], EbpError> {
        let xn = self.normalise_input(x);
        let yn = self.normalise_output(y);
        let f = self.forward_normalised(&xn);
        let mut e = [0.0; OUT];
        for o in 0..OUT {
            e[o] = yn[o] - f[o];
        }
        if !(e.iter().all(|v| v.is_finite()) && xn.iter().all(|v| v.is_finite())) {
            return Err(EbpError::NotFinite);
        }
        let n = self.n;
        let lim = rates.max_step;
        let g = self.gamma;
        // γ gradient and center updates use the weights before this step's change.
        let mut gamma_grad = 0.0;
        let (wc, we) = (rates.centers * 2.0 * g, rates.weights);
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
                w0[i] += (we * e[0] * phi[i]).clamp(-lim, lim);
                w1[i] += (we * e[1] * phi[i]).clamp(-lim, lim);
                w2[i] += (we * e[2] * phi[i]).clamp(-lim, lim);
            }
        }
        for (b, &eo) in self.bias.iter_mut().zip(&e) {
            *b += (rates.bias * eo).clamp(-lim, lim);
        }
        let dg = (rates.gamma * gamma_grad).clamp(-lim * g, lim * g);
        self.gamma = (g - dg).max(1e-6);
        Ok(e)
    }

    /// True when every parameter is finite.
    pub fn is_finite(&self) -> bool {
        self.gamma.is_finite()
            && self.bias.iter().all(|v| v.is_finite())
            && self.weights.iter().all(|v| v.is_finite())
            && self.centers.iter().all(|v| v.is_finite())
    }

    /// Multiply–add count of one forward pass (for the benchmarks' FLOP figures).
    pub fn forward_flops(&self) -> u64 {
        // distance: 3 per center and dimension; exp: ~25; output: 2 per center and output.
        (self.n as u64) * (3 * DIM as u64 + 25 + 2 * OUT as u64)
    }

    /// FLOPs of one EBP step: a forward pass plus the updates.
    pub fn ebp_flops(&self) -> u64 {
        self.forward_flops() + (self.n as u64) * (6 + 4 * DIM as u64 + 3 * 3 + 2)
    }
}
