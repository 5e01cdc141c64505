//! Seeded synthetic data for tests and benchmarks: z-scored 10-d inputs (or
//! any `d ≥ 10`) and three smooth nonlinear "torque-like" outputs plus noise,
//! each z-scored.

/// SplitMix64 with Box–Muller normals; tiny, seedable, portable.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)`.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal.
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// `n` rows of `d` inputs and three outputs.
#[derive(Clone, Debug)]
pub struct Dataset {
    pub n: usize,
    pub d: usize,
    /// Row-major `n × d`.
    pub x: Vec<f64>,
    pub y: [Vec<f64>; 3],
}

impl Dataset {
    /// Rows `range` as a new data set.
    pub fn slice(&self, range: std::ops::Range<usize>) -> Dataset {
        let d = self.d;
        Dataset {
            n: range.len(),
            d,
            x: self.x[range.start * d..range.end * d].to_vec(),
            y: [
                self.y[0][range.clone()].to_vec(),
                self.y[1][range.clone()].to_vec(),
                self.y[2][range].to_vec(),
            ],
        }
    }

    pub fn ys(&self) -> [&[f64]; 3] {
        [&self.y[0], &self.y[1], &self.y[2]]
    }
}

/// Z-scores each column of a row-major `n × d` matrix in place.
pub fn zscore_columns(x: &mut [f64], d: usize) {
    let n = x.len() / d;
    if n == 0 {
        return;
    }
    for k in 0..d {
        let mean = (0..n).map(|i| x[i * d + k]).sum::<f64>() / n as f64;
        let var = (0..n).map(|i| (x[i * d + k] - mean).powi(2)).sum::<f64>() / n as f64;
        let sd = if var > 0.0 { var.sqrt() } else { 1.0 };
        for i in 0..n {
            x[i * d + k] = (x[i * d + k] - mean) / sd;
        }
    }
}

/// Correlated Gaussian inputs (each column z-scored), row-major `n × d`.
fn inputs(rng: &mut Rng, n: usize, d: usize) -> Vec<f64> {
    let mut x = vec![0.0; n * d];
    for r in x.chunks_exact_mut(d) {
        let mut prev = 0.0;
        for v in r.iter_mut() {
            *v = 0.8 * rng.normal() + 0.45 * prev;
            prev = *v;
        }
    }
    zscore_columns(&mut x, d);
    x
}

fn finish(n: usize, d: usize, x: Vec<f64>, mut y: [Vec<f64>; 3]) -> Dataset {
    for yo in &mut y {
        zscore_columns(yo, 1);
    }
    Dataset { n, d, x, y }
}

/// Arm-dynamics-like regression data, the benchmark set: z-scored correlated
/// Gaussian inputs read as two joint positions, velocities and accelerations
/// plus four further signals; outputs are two-link-arm torques (inertia terms
/// in `cos q2`, Coriolis terms in `sin q2`, gravity terms in `cos q1`,
/// `cos(q1 + q2)`) and a third smooth function, plus Gaussian noise of
/// standard deviation `noise` (in units of the unnormalised outputs, whose
/// standard deviations are ≈ 0.5–1), each output then z-scored.
/// Deterministic in `(n, d, seed, noise)`.
///
/// # Panics
/// If `d < 10`.
pub fn arm_like(n: usize, d: usize, seed: u64, noise: f64) -> Dataset {
    assert!(d >= 10, "arm_like needs d >= 10");
    let mut rng = Rng::new(seed);
    let x = inputs(&mut rng, n, d);
    let mut y = [vec![0.0; n], vec![0.0; n], vec![0.0; n]];
    for (i, v) in x.chunks_exact(d).enumerate() {
        let (q1, q2, dq1, dq2, ddq1, ddq2) = (
            0.5 * v[0],
            0.5 * v[1],
            0.5 * v[2],
            0.5 * v[3],
            0.5 * v[4],
            0.5 * v[5],
        );
        let (c2, s2) = (q2.cos(), q2.sin());
        y[0][i] = (1.0 + 0.5 * c2) * ddq1 + (0.3 + 0.25 * c2) * ddq2
            - 0.25 * s2 * (2.0 * dq1 * dq2 + dq2 * dq2)
            + 0.8 * q1.cos()
            + 0.3 * (q1 + q2).cos()
            + 0.1 * v[6]
            + noise * rng.normal();
        y[1][i] = (0.3 + 0.25 * c2) * ddq1
            + 0.3 * ddq2
            + 0.25 * s2 * dq1 * dq1
            + 0.3 * (q1 + q2).cos()
            + 0.1 * v[7]
            + noise * rng.normal();
        y[2][i] = 0.5 * (0.5 * v[8]).sin()
            + 0.2 * v[9] * q1.cos()
            + 0.2 * dq1
            + 0.1 * ddq2
            + noise * rng.normal();
    }
    finish(n, d, x, y)
}

/// A harder set: higher-frequency functions of all ten inputs plus noise, so
/// nearly every point is a support vector (stress test for the solver).
///
/// # Panics
/// If `d < 10`.
pub fn rough(n: usize, d: usize, seed: u64, noise: f64) -> Dataset {
    assert!(d >= 10, "rough needs d >= 10");
    let mut rng = Rng::new(seed);
    let x = inputs(&mut rng, n, d);
    let mut y = [vec![0.0; n], vec![0.0; n], vec![0.0; n]];
    for (i, v) in x.chunks_exact(d).enumerate() {
        y[0][i] = v[0].sin()
            + 0.5 * v[1] * v[2]
            + 0.3 * (v[3] + v[4]).cos()
            + 0.2 * v[5]
            + noise * rng.normal();
        y[1][i] = (v[0] - v[6]).cos() * v[7]
            + 0.4 * (2.0 * v[8]).sin()
            + 0.1 * v[9] * v[9]
            + noise * rng.normal();
        y[2][i] = (v[1] + v[3]).tanh()
            + 0.3 * v[4] * v[5]
            + 0.2 * (v[6] + v[9]).sin()
            + 0.25 * v[2]
            + noise * rng.normal();
    }
    finish(n, d, x, y)
}
