//! Fitting: z-score normalisation, one ε-SVR with Gaussian kernel per output (reach-svr), merged
//! into one RBF network with shared centers (SPEC §3, §7).

use std::collections::HashMap;

use rand::seq::index;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use reach_shared::model::Model;
use reach_shared::rbf::{DIM, InputFrame, OUT, RbfNetwork, RbfParams, YawScale};
use reach_svr::SvrParams;

use super::data::Dataset;

/// Settings of one fit.
#[derive(Debug, Clone, PartialEq)]
pub struct FitConfig {
    pub train_size: usize,
    pub gamma: f64,
    pub epsilon: f64,
    pub c: f64,
    pub seed: u64,
    pub tol: f64,
    pub cache_mb: usize,
    /// ε for the rows near the end of a move (‖e‖ < [`END_RADIUS_M`]); `None`: `epsilon`
    /// everywhere. A narrower tube there is a tighter static fit, which sets the final error.
    pub epsilon_end: Option<f64>,
    /// Output normalisation (mean, scale per joint, Nm) to use instead of the train set's own.
    /// The ε-tube is in these units, so a recipe whose later train sets are dominated by larger
    /// torques (DAgger states) can keep the tube, in Nm, of its base data.
    pub output_norm: Option<([f64; OUT], [f64; OUT])>,
    /// The ε-tube per joint in Nm instead of `epsilon` (converted with each fit's output
    /// scale): the end error a joint's static torque error causes differs by joint (the
    /// elbow's is the largest, docs/learning.md). Not combined with `epsilon_end`.
    pub epsilon_nm: Option<[f64; OUT]>,
    /// A factor on the tube of the rows near the end of a move ([`near_end`]), whichever tube
    /// the fit has (`epsilon` or `epsilon_nm`); `None`: 1. The static fit at rest sets the
    /// frozen end error, and a tube narrowed everywhere spends the network on the transients
    /// (docs/learning.md). Not combined with `epsilon_end`.
    pub end_tube: Option<f64>,
    /// The box constraint C of the rows near the end of a move ([`near_end`]) instead of `c`;
    /// `None`: `c`. At the recipe's C = 100 the box, not the tube, binds the static fit
    /// (docs/learning.md), and a larger C everywhere changes the transients too. Not combined
    /// with `epsilon_end` or `end_tube`.
    pub end_c: Option<f64>,
    /// The box constraint C of the rows whose tip is within [`AXIS_C_RHO_M`] of the yaw axis
    /// ([`near_axis`]) instead of `c` (or of `end_c`, where a row is near both); `None`: `c`.
    /// There a yaw torque error turns into a tip error about 1/ρ times larger (the yaw
    /// inertia goes as ρ², the lever as ρ), and the teacher's torques there are tens of Nm, so
    /// the fit the box allows is far coarser than the tip needs (docs/learning.md). Not
    /// combined with `epsilon_end` or `end_tube`.
    pub axis_c: Option<f64>,
    /// A weight per input column on the z-scored inputs (the model's `input_scale` becomes the
    /// column's deviation divided by its weight); `None`: 1 everywhere, plain z-scores. With
    /// one γ the Gaussian kernel is isotropic in the scaled inputs, so a weight is the inverse
    /// of the kernel's length scale in that input (automatic relevance determination, fixed by
    /// hand; the DAgger refits' spread grid stays on plain z-scores): the torque
    /// is smooth in C, q̇ and e (nearly linear) and does not depend on the yaw q1 at rest, but it
    /// bends sharply with the pitch joints (gravity, inertia, the Jacobian's inverse).
    pub input_weights: Option<[f64; DIM]>,
    /// The frame the network sees the tip error in ([`InputFrame`]): `Arm` turns every row's
    /// error by −q1 and drops q1 before the z-scores, and the model says so (format version 2).
    pub input_frame: InputFrame,
    /// The yaw output fitted over the nominal arm's yaw-inertia factor ([`YawScale`]): every
    /// row's τ1 is divided by s(q) before the z-scores, the model says so (format version 3)
    /// and its inference multiplies back. The tube (`epsilon_nm`'s first value) is then in Nm
    /// at the reference inertia. `None`: plain τ1 (SPEC §3).
    pub yaw_scale: Option<YawScale>,
}

/// The rows that `FitConfig::epsilon_end` applies to: tip error below this, m.
pub const END_RADIUS_M: f64 = 0.01;

/// A row (x) near the end of its move: tip error below [`END_RADIUS_M`].
pub fn near_end(x: &[f64]) -> bool {
    super::data::speed_and_error(x).1 < END_RADIUS_M
}

/// The rows that `FitConfig::axis_c` applies to: tip within this of the yaw axis, m.
pub const AXIS_C_RHO_M: f64 = 0.2;

/// The tip's horizontal distance from the yaw axis (m) of a row (SPEC §3's input): it depends
/// on the pitch joints only.
pub fn axis_rho(x: &[f64]) -> f64 {
    let r = reach_shared::arm::forward_kinematics(&[0.0, x[1], x[2]]);
    r.x.hypot(r.y)
}

/// A row whose tip is within [`AXIS_C_RHO_M`] of the yaw axis ([`axis_rho`]).
pub fn near_axis(x: &[f64]) -> bool {
    axis_rho(x) < AXIS_C_RHO_M
}

impl Default for FitConfig {
    fn default() -> Self {
        FitConfig {
            train_size: 10_000,
            gamma: 0.1,
            epsilon: 0.01,
            c: 100.0,
            seed: 1,
            tol: 1e-3,
            cache_mb: 2048,
            epsilon_end: None,
            output_norm: None,
            epsilon_nm: None,
            end_tube: None,
            end_c: None,
            axis_c: None,
            input_weights: None,
            input_frame: InputFrame::World,
            yaw_scale: None,
        }
    }
}

/// Mean and standard deviation per column (a zero deviation becomes 1).
pub fn zscore(v: &[f64], cols: usize) -> (Vec<f64>, Vec<f64>) {
    zscore_rows(v.chunks_exact(cols), cols)
}

/// [`zscore`] over any rows of `cols` values (in their order), e.g. a subset of a dataset's.
pub fn zscore_rows<'a, I>(rows: I, cols: usize) -> (Vec<f64>, Vec<f64>)
where
    I: Iterator<Item = &'a [f64]> + Clone,
{
    let n = rows.clone().count();
    let mut mean = vec![0.0; cols];
    let mut var = vec![0.0; cols];
    for r in rows.clone() {
        for (m, x) in mean.iter_mut().zip(r) {
            *m += x;
        }
    }
    mean.iter_mut().for_each(|m| *m /= n as f64);
    for r in rows {
        for ((s, x), m) in var.iter_mut().zip(r).zip(&mean) {
            *s += (x - m) * (x - m);
        }
    }
    let scale = var
        .iter()
        .map(|s| {
            let sd = (s / n as f64).sqrt();
            if sd > 1e-12 { sd } else { 1.0 }
        })
        .collect();
    (mean, scale)
}

/// A random subset of `k` distinct row indices (sorted), seeded.
pub fn pick(n: usize, k: usize, seed: u64) -> Vec<usize> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut v = index::sample(&mut rng, n, k.min(n)).into_vec();
    v.sort_unstable();
    v
}

/// Width of a [`pick_spread`] cell, in standard deviations of each input column.
pub const SPREAD_CELL_SD: f64 = 2.0;

/// `k` distinct row indices of `d` (sorted), seeded. The rows near the end of a move (tip
/// error below [`END_RADIUS_M`]) keep their uniform share, drawn uniformly. The others are drawn
/// with a weight that falls with how crowded a row's neighbourhood is: `count^(−alpha)`, where
/// `count` is the number of those rows in its cell of a grid over their z-scored inputs
/// ([`SPREAD_CELL_SD`] wide in every column). `alpha = 0` is a uniform draw of all rows;
/// `alpha = 1` draws every occupied cell about equally. `end_share`, where given, is the share
/// of the `k` drawn from the rows near the end instead of their share of `d` (a study option,
/// `train --dagger-end-share`).
///
/// Why: a uniform pick mirrors the density of the states visited, so a region the network
/// visits rarely (the move starts near the yaw axis where R8e loses arms, docs/learning.md)
/// gets a handful of rows in one fit and none in the next, and its hole comes and goes from
/// round to round. The rows near the end are kept out of the weighting because they are the
/// densest cells by far, and they set the final error: a first version that weighted them too
/// (session 20) fitted 19k centers of 20k rows and ended the moves 3× farther off. The draw
/// is weighted sampling without replacement by Efraimidis–Spirakis keys (`ln u / w`, the k
/// largest), one pass over the rows and no crate for it.
pub fn pick_spread(
    d: &Dataset,
    k: usize,
    seed: u64,
    alpha: f64,
    end_share: Option<f64>,
) -> Vec<usize> {
    let n = d.len();
    let k = k.min(n);
    if (alpha == 0.0 && end_share.is_none()) || k == n {
        return pick(n, k, seed);
    }
    let (end, moving): (Vec<usize>, Vec<usize>) =
        (0..n).partition(|&i| near_end(&d.x[i * DIM..(i + 1) * DIM]));
    let k_end = match end_share {
        None => k as f64 * end.len() as f64 / n as f64,
        Some(f) => k as f64 * f,
    };
    // With a share that asks for more rows of one kind than there are, the other kind fills
    // the rest, so the draw still has k rows (their own share never does).
    let k_end = (k_end.round() as usize)
        .min(end.len())
        .max(k.saturating_sub(moving.len()));
    let k_moving = k - k_end;
    let mut v: Vec<usize> = pick(end.len(), k_end, seed)
        .into_iter()
        .map(|j| end[j])
        .collect();
    // The grid over the moving rows' z-scored inputs.
    let rows = moving.iter().map(|&i| &d.x[i * DIM..(i + 1) * DIM]);
    let (mean, sd) = zscore_rows(rows.clone(), DIM);
    let cells: Vec<[i32; DIM]> = rows
        .map(|r| {
            core::array::from_fn(|c| ((r[c] - mean[c]) / (sd[c] * SPREAD_CELL_SD)).floor() as i32)
        })
        .collect();
    let mut count: HashMap<[i32; DIM], u32> = HashMap::new();
    for c in &cells {
        *count.entry(*c).or_insert(0) += 1;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_5eed);
    let mut keys: Vec<(f64, usize)> = cells
        .iter()
        .zip(&moving)
        .map(|(c, &i)| {
            // u in (0, 1]: ln u is finite; the weight is count^(−alpha), so the key ln u / w is
            // ln u · count^alpha.
            let u = 1.0 - rng.random::<f64>();
            (u.ln() * (count[c] as f64).powf(alpha), i)
        })
        .collect();
    // The k largest keys (ties broken by index, so the draw is fully determined by the seed).
    let by_key = |a: &(f64, usize), b: &(f64, usize)| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1));
    if k_moving < keys.len() {
        keys.select_nth_unstable_by(k_moving, by_key);
    }
    v.extend(keys[..k_moving].iter().map(|&(_, i)| i));
    v.sort_unstable();
    let mut sizes: Vec<u32> = count.values().copied().collect();
    sizes.sort_unstable();
    eprintln!(
        "spread pick: {k} of {n} rows ({k_end} of {} near the end, uniform), alpha {alpha}, {} cells of the others (rows per cell: median {}, max {})",
        end.len(),
        sizes.len(),
        sizes.get(sizes.len() / 2).copied().unwrap_or(0),
        sizes.last().copied().unwrap_or(0)
    );
    v
}

/// The outcome of a fit.
pub struct Fitted {
    pub model: Model,
    pub seconds: f64,
    pub dual_objectives: [f64; 3],
    #[allow(dead_code)]
    pub iterations: [usize; 3],
}

/// Fits a network on `train` (all of its rows).
pub fn fit(train: &Dataset, cfg: &FitConfig, meta: HashMap<String, String>) -> Fitted {
    let n = train.len();
    // The rows as the network sees them (a copy only when the frame turns them).
    let rows: std::borrow::Cow<[f64]> = match cfg.input_frame {
        InputFrame::World => (&train.x[..]).into(),
        f => train
            .x
            .chunks_exact(DIM)
            .flat_map(|r| f.apply(r.try_into().expect("DIM columns")))
            .collect::<Vec<f64>>()
            .into(),
    };
    let (im, mut is) = zscore(&rows, DIM);
    if let Some(w) = cfg.input_weights {
        for (s, w) in is.iter_mut().zip(w) {
            *s /= w;
        }
    }
    // The targets in the network's units (a copy only with a yaw scale).
    let targets: std::borrow::Cow<[f64]> = match cfg.yaw_scale {
        None => (&train.y[..]).into(),
        Some(s) => train
            .x
            .chunks_exact(DIM)
            .zip(train.y.chunks_exact(OUT))
            .flat_map(|(x, y)| [y[0] / s.factor(x[1], x[2]), y[1], y[2]])
            .collect::<Vec<f64>>()
            .into(),
    };
    let (om, os) = match cfg.output_norm {
        Some((m, s)) => (m.to_vec(), s.to_vec()),
        None => zscore(&targets, OUT),
    };
    let mut xn = vec![0.0; n * DIM];
    for (i, r) in rows.chunks_exact(DIM).enumerate() {
        for d in 0..DIM {
            xn[i * DIM + d] = (r[d] - im[d]) / is[d];
        }
    }
    let mut yn: [Vec<f64>; OUT] = [vec![0.0; n], vec![0.0; n], vec![0.0; n]];
    for (i, r) in targets.chunks_exact(OUT).enumerate() {
        for o in 0..OUT {
            yn[o][i] = (r[o] - om[o]) / os[o];
        }
    }
    let p = SvrParams {
        gamma: cfg.gamma,
        c: cfg.c,
        epsilon: cfg.epsilon,
        tol: cfg.tol,
        cache_mb: cfg.cache_mb,
        ..SvrParams::default()
    };
    let t = std::time::Instant::now();
    let ys = [&yn[0][..], &yn[1][..], &yn[2][..]];
    let eps_out: Option<[f64; OUT]> = cfg
        .epsilon_nm
        .map(|e| core::array::from_fn(|o| e[o] / os[o]));
    let f = if cfg.end_c.is_some() || cfg.axis_c.is_some() {
        assert!(
            cfg.epsilon_end.is_none() && cfg.end_tube.is_none(),
            "end_c and axis_c cannot be combined with epsilon_end or end_tube"
        );
        let tube = eps_out.unwrap_or([cfg.epsilon; OUT]);
        let c_rows: Vec<f64> = train
            .x
            .chunks_exact(DIM)
            .map(|r| match (cfg.axis_c, cfg.end_c) {
                (Some(c), _) if near_axis(r) => c,
                (_, Some(c)) if near_end(r) => c,
                _ => cfg.c,
            })
            .collect();
        reach_svr::fit_three_with_row_c(&xn, DIM, ys, &p, tube, &c_rows)
    } else if let Some(k) = cfg.end_tube {
        assert!(
            cfg.epsilon_end.is_none(),
            "end_tube and epsilon_end cannot be combined"
        );
        let tube = eps_out.unwrap_or([cfg.epsilon; OUT]);
        let end: Vec<bool> = train.x.chunks_exact(DIM).map(near_end).collect();
        let rows: [Vec<f64>; OUT] = core::array::from_fn(|o| {
            let t = tube[o];
            end.iter().map(|&e| if e { k * t } else { t }).collect()
        });
        let rows = [&rows[0][..], &rows[1][..], &rows[2][..]];
        reach_svr::fit_three_with_row_output_eps(&xn, DIM, ys, &p, rows)
    } else {
        match (cfg.epsilon_end, eps_out) {
            (None, None) => reach_svr::fit_three(&xn, DIM, ys, &p),
            (None, Some(e)) => reach_svr::fit_three_with_output_eps(&xn, DIM, ys, &p, e),
            (Some(_), Some(_)) => panic!("epsilon_nm and epsilon_end cannot be combined"),
            (Some(end), None) => {
                let eps: Vec<f64> = train
                    .x
                    .chunks_exact(DIM)
                    .map(|r| if near_end(r) { end } else { cfg.epsilon })
                    .collect();
                reach_svr::fit_three_with_eps(&xn, DIM, ys, &p, &eps)
            }
        }
    };
    let seconds = t.elapsed().as_secs_f64();
    let centers = f.centers(&xn, DIM);
    let mut metadata = meta;
    for (k, v) in [
        ("train_size", n.to_string()),
        ("gamma", cfg.gamma.to_string()),
        ("epsilon", cfg.epsilon.to_string()),
        ("c_svr", cfg.c.to_string()),
        ("tol", cfg.tol.to_string()),
        ("seed", cfg.seed.to_string()),
        ("centers", f.support.len().to_string()),
        (
            "solver",
            "reach-svr SMO (WSS2, shrinking, shared f32 kernel cache)".into(),
        ),
    ] {
        metadata.insert(k.into(), v);
    }
    if cfg.output_norm.is_some() {
        metadata.insert("output_norm_from".into(), "base data".into());
    }
    if let Some(nm) = cfg.epsilon_nm {
        // As the option is written: "A,B,C" (Nm per joint).
        metadata.insert("epsilon_nm".into(), comma_list(&nm));
    }
    if let Some(w) = cfg.input_weights {
        metadata.insert("input_weights".into(), comma_list(&w));
    }
    if let Some(c) = cfg.end_c {
        metadata.insert("end_c".into(), c.to_string());
        metadata.insert("epsilon_end_radius_m".into(), END_RADIUS_M.to_string());
    }
    if let Some(c) = cfg.axis_c {
        metadata.insert("axis_c".into(), c.to_string());
        metadata.insert("axis_c_rho_m".into(), AXIS_C_RHO_M.to_string());
    }
    if let Some(k) = cfg.end_tube {
        metadata.insert("end_tube".into(), k.to_string());
        metadata.insert("epsilon_end_radius_m".into(), END_RADIUS_M.to_string());
    }
    if let Some(end) = cfg.epsilon_end {
        metadata.insert("epsilon_end".into(), end.to_string());
        metadata.insert("epsilon_end_radius_m".into(), END_RADIUS_M.to_string());
    }
    let model = Model {
        params: RbfParams {
            centers,
            weights: f.weights.clone(),
            bias: f.bias,
            gamma: cfg.gamma,
            input_mean: im.try_into().unwrap(),
            input_scale: is.try_into().unwrap(),
            output_mean: om.try_into().unwrap(),
            output_scale: os.try_into().unwrap(),
            frame: cfg.input_frame,
            yaw_scale: cfg.yaw_scale,
        },
        metadata,
    };
    Fitted {
        model,
        seconds,
        dual_objectives: [0, 1, 2].map(|o| f.per_output[o].dual_objective),
        iterations: [0, 1, 2].map(|o| f.per_output[o].iterations),
    }
}

/// Numbers as the options that set them are written: "A,B,C" (metadata values).
fn comma_list(v: &[f64]) -> String {
    let v: Vec<String> = v.iter().map(f64::to_string).collect();
    v.join(",")
}

/// Root-mean-square torque error per joint (Nm) of `net` on `data`.
pub fn rmse(net: &mut RbfNetwork, data: &Dataset) -> [f64; OUT] {
    let mut se = [0.0; OUT];
    for i in 0..data.len() {
        let (x, y) = data.row(i);
        let p = net.predict(&x);
        for o in 0..OUT {
            se[o] += (p[o] - y[o]).powi(2);
        }
    }
    se.map(|s| (s / data.len().max(1) as f64).sqrt())
}
