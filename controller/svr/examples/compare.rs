//! Benchmark: reach-svr (3 outputs, shared cache) vs libsvm-rs (3 outputs
//! sequentially) vs scikit-learn's `SVR` (C LIBSVM, via
//! `controller/svr/bench/sklearn_svr.py`) on the same synthetic 10-d data.
//!
//! ```text
//! cargo run --release -p reach-svr --example compare -- --n 10000 [--test 2000] [--seed 1]
//!     [--noise 0.1] [--cache-mb 1024] [--no-libsvm] [--no-sklearn] [--sequential]
//!     [--python python3] [--workdir /tmp/reach-svr-bench] [--write-data-only]
//! ```
//!
//! Every model's dual objective is recomputed the same way in f64
//! (`½βᵀKβ − yᵀβ + ε Σ|β|`, exact `exp`), and every held-out RMSE is computed
//! from the returned coefficients by the same f64 predictor.

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use rayon::prelude::*;
use reach_svr::synth::{Dataset, arm_like};
use reach_svr::{SvrParams, fit_one, fit_three, gaussian};

struct Args {
    n: usize,
    test: usize,
    seed: u64,
    noise: f64,
    cache_mb: usize,
    libsvm: bool,
    sklearn: bool,
    sequential: bool,
    write_only: bool,
    python: String,
    workdir: PathBuf,
}

fn parse() -> Args {
    let mut a = Args {
        n: 10_000,
        test: 2_000,
        seed: 1,
        noise: 0.1,
        cache_mb: 1024,
        libsvm: true,
        sklearn: true,
        sequential: false,
        write_only: false,
        python: "python3".into(),
        workdir: std::env::temp_dir().join("reach-svr-bench"),
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let mut val = || it.next().unwrap_or_else(|| panic!("{k} needs a value"));
        match k.as_str() {
            "--n" => a.n = val().parse().expect("--n"),
            "--test" => a.test = val().parse().expect("--test"),
            "--seed" => a.seed = val().parse().expect("--seed"),
            "--noise" => a.noise = val().parse().expect("--noise"),
            "--cache-mb" => a.cache_mb = val().parse().expect("--cache-mb"),
            "--python" => a.python = val(),
            "--workdir" => a.workdir = val().into(),
            "--no-libsvm" => a.libsvm = false,
            "--no-sklearn" => a.sklearn = false,
            "--sequential" => a.sequential = true,
            "--write-data-only" => a.write_only = true,
            _ => panic!("unknown argument {k}"),
        }
    }
    a
}

/// One output's model as coefficients over the training rows.
struct Model {
    coef: Vec<f64>,
    bias: f64,
}

/// Per solver: dual objectives, SV counts, union SV count, held-out RMSEs.
type Stats = (Vec<f64>, Vec<usize>, usize, Vec<f64>);

struct Row {
    name: String,
    seconds: f64,
    cpu_seconds: f64,
    models: Vec<Model>,
    reported_obj: Option<[f64; 3]>,
}

/// User + system CPU seconds of this process so far (Linux `/proc/self/stat`).
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<&str> = after.split_whitespace().collect();
    let ticks = |i: usize| {
        f.get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(f64::NAN)
    };
    // Fields 14 and 15 of the stat line are at 11 and 12 after the command name.
    (ticks(11) + ticks(12)) / 100.0
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .unwrap_or_default()
        .trim()
        .to_string()
}

fn exact_obj(tr: &Dataset, y: &[f64], m: &Model, p: &SvrParams) -> f64 {
    let d = tr.d;
    let sv: Vec<usize> = (0..tr.n).filter(|&i| m.coef[i] != 0.0).collect();
    let quad: f64 = sv
        .par_iter()
        .map(|&i| {
            let xi = &tr.x[i * d..(i + 1) * d];
            let mut s = 0.0;
            for &j in &sv {
                s += m.coef[j] * gaussian(xi, &tr.x[j * d..(j + 1) * d], p.gamma);
            }
            m.coef[i] * s
        })
        .collect::<Vec<f64>>()
        .iter()
        .sum();
    let lin: f64 = sv
        .iter()
        .map(|&i| -y[i] * m.coef[i] + p.epsilon * m.coef[i].abs())
        .sum();
    0.5 * quad + lin
}

fn rmse(tr: &Dataset, te: &Dataset, o: usize, m: &Model, gamma: f64) -> f64 {
    let d = tr.d;
    let sv: Vec<usize> = (0..tr.n).filter(|&i| m.coef[i] != 0.0).collect();
    let se: f64 = (0..te.n)
        .into_par_iter()
        .map(|t| {
            let xt = &te.x[t * d..(t + 1) * d];
            let mut f = m.bias;
            for &i in &sv {
                f += m.coef[i] * gaussian(&tr.x[i * d..(i + 1) * d], xt, gamma);
            }
            (f - te.y[o][t]).powi(2)
        })
        .collect::<Vec<f64>>()
        .iter()
        .sum();
    (se / te.n as f64).sqrt()
}

fn run_libsvm(tr: &Dataset, p: &SvrParams) -> Row {
    use libsvm_rs::train::svm_train;
    use libsvm_rs::{KernelType, SvmNode, SvmParameter, SvmProblem, SvmType};
    libsvm_rs::set_quiet(true);
    let d = tr.d;
    let instances: Vec<Vec<SvmNode>> = (0..tr.n)
        .map(|i| {
            (0..d)
                .map(|k| SvmNode {
                    index: k as i32 + 1,
                    value: tr.x[i * d + k],
                })
                .collect()
        })
        .collect();
    let param = SvmParameter {
        svm_type: SvmType::EpsilonSvr,
        kernel_type: KernelType::Rbf,
        gamma: p.gamma,
        c: p.c,
        p: p.epsilon,
        eps: p.tol,
        cache_size: p.cache_mb as f64,
        shrinking: p.shrinking,
        ..Default::default()
    };
    let t0 = Instant::now();
    let c0 = cpu_seconds();
    let mut models = Vec::new();
    for o in 0..3 {
        let prob = SvmProblem {
            labels: tr.y[o].clone(),
            instances: instances.clone(),
        };
        let m = svm_train(&prob, &param);
        let mut coef = vec![0.0; tr.n];
        for (k, &idx) in m.sv_indices.iter().enumerate() {
            coef[idx - 1] = m.sv_coef[0][k];
        }
        models.push(Model {
            coef,
            bias: -m.rho[0],
        });
    }
    Row {
        name: "libsvm-rs 0.9 (3 outputs sequential, 1 thread)".into(),
        seconds: t0.elapsed().as_secs_f64(),
        cpu_seconds: cpu_seconds() - c0,
        models,
        reported_obj: None,
    }
}

fn write_f64(path: &std::path::Path, v: &[f64]) {
    let mut b = Vec::with_capacity(v.len() * 8);
    for x in v {
        b.extend_from_slice(&x.to_le_bytes());
    }
    std::fs::write(path, b).expect("write data file");
}

fn write_data(a: &Args, tr: &Dataset, p: &SvrParams) {
    std::fs::create_dir_all(&a.workdir).expect("workdir");
    write_f64(&a.workdir.join("x.f64"), &tr.x);
    for o in 0..3 {
        write_f64(&a.workdir.join(format!("y{o}.f64")), &tr.y[o]);
    }
    let meta = serde_json::json!({
        "n": tr.n, "d": tr.d, "gamma": p.gamma, "C": p.c, "epsilon": p.epsilon,
        "tol": p.tol, "cache_size": p.cache_mb, "shrinking": p.shrinking,
    });
    std::fs::write(a.workdir.join("meta.json"), meta.to_string()).expect("meta");
}

fn run_sklearn(a: &Args, tr: &Dataset, p: &SvrParams) -> Option<Row> {
    write_data(a, tr, p);
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("bench/sklearn_svr.py");
    let out = Command::new(&a.python)
        .arg(&script)
        .arg(&a.workdir)
        .output();
    let out = match out {
        Ok(o) if o.status.success() => o,
        Ok(o) => {
            eprintln!(
                "sklearn script failed: {}",
                String::from_utf8_lossy(&o.stderr)
            );
            return None;
        }
        Err(e) => {
            eprintln!("cannot run {}: {e}", a.python);
            return None;
        }
    };
    let _ = out;
    let res: serde_json::Value =
        serde_json::from_slice(&std::fs::read(a.workdir.join("result.json")).expect("result.json"))
            .expect("json");
    let mut models = Vec::new();
    let mut objs = [0.0; 3];
    for o in 0..3 {
        let r = &res["outputs"][o];
        let mut coef = vec![0.0; tr.n];
        let sup = r["support"].as_array().expect("support");
        let dc = r["dual_coef"].as_array().expect("dual_coef");
        for (s, c) in sup.iter().zip(dc) {
            coef[s.as_u64().expect("index") as usize] = c.as_f64().expect("coef");
        }
        objs[o] = r["obj"].as_f64().unwrap_or(f64::NAN);
        models.push(Model {
            coef,
            bias: r["intercept"].as_f64().expect("intercept"),
        });
    }
    Some(Row {
        name: format!(
            "scikit-learn {} SVR (3 outputs sequential, 1 thread)",
            res["version"].as_str().unwrap_or("?")
        ),
        seconds: res["seconds"].as_f64().expect("seconds"),
        cpu_seconds: res["cpu_seconds"].as_f64().unwrap_or(f64::NAN),
        models,
        reported_obj: Some(objs),
    })
}

fn main() {
    let a = parse();
    let p = SvrParams {
        cache_mb: a.cache_mb,
        ..SvrParams::default()
    };
    let all = arm_like(a.n + a.test, 10, a.seed, a.noise);
    let tr = all.slice(0..a.n);
    let te = all.slice(a.n..a.n + a.test);
    println!(
        "n = {} train, {} test, d = {}, gamma = {}, C = {}, epsilon = {}, tol = {}, cache = {} MiB, noise = {}, seed = {}, rayon threads = {}",
        a.n,
        a.test,
        tr.d,
        p.gamma,
        p.c,
        p.epsilon,
        p.tol,
        p.cache_mb,
        a.noise,
        a.seed,
        rayon::current_num_threads()
    );

    let mut rows = Vec::new();
    if a.write_only {
        write_data(&a, &tr, &p);
        println!("wrote {}", a.workdir.display());
        return;
    }
    println!("load average before: {}", loadavg());
    let t0 = Instant::now();
    let c0 = cpu_seconds();
    let fit = fit_three(&tr.x, tr.d, tr.ys(), &p);
    let secs = t0.elapsed().as_secs_f64();
    eprintln!(
        "reach-svr: {secs:.2} s, iterations {:?}, cache {:?}, union SVs {}",
        fit.per_output
            .iter()
            .map(|s| s.iterations)
            .collect::<Vec<_>>(),
        fit.cache,
        fit.support.len()
    );
    rows.push(Row {
        name: "reach-svr fit_three (shared cache, 2 cores)".into(),
        seconds: secs,
        cpu_seconds: cpu_seconds() - c0,
        reported_obj: Some([
            fit.per_output[0].dual_objective,
            fit.per_output[1].dual_objective,
            fit.per_output[2].dual_objective,
        ]),
        models: fit
            .per_output
            .iter()
            .map(|s| Model {
                coef: s.coef.clone(),
                bias: s.bias,
            })
            .collect(),
    });
    if a.sequential {
        let t0 = Instant::now();
        let c0 = cpu_seconds();
        let sols: Vec<_> = (0..3).map(|o| fit_one(&tr.x, tr.d, &tr.y[o], &p)).collect();
        let secs = t0.elapsed().as_secs_f64();
        rows.push(Row {
            name: "reach-svr fit_one x3 (sequential, separate caches)".into(),
            seconds: secs,
            cpu_seconds: cpu_seconds() - c0,
            reported_obj: Some([
                sols[0].dual_objective,
                sols[1].dual_objective,
                sols[2].dual_objective,
            ]),
            models: sols
                .into_iter()
                .map(|s| Model {
                    coef: s.coef,
                    bias: s.bias,
                })
                .collect(),
        });
    }
    if a.libsvm {
        let r = run_libsvm(&tr, &p);
        eprintln!("libsvm-rs: {:.2} s", r.seconds);
        rows.push(r);
    }
    if a.sklearn
        && let Some(r) = run_sklearn(&a, &tr, &p)
    {
        eprintln!("sklearn: {:.2} s", r.seconds);
        rows.push(r);
    }

    println!("load average after: {}", loadavg());
    println!();
    let sk = rows.iter().position(|r| r.name.starts_with("scikit-learn"));
    let stats: Vec<Stats> = rows
        .iter()
        .map(|r| {
            let objs = (0..3)
                .map(|o| exact_obj(&tr, &tr.y[o], &r.models[o], &p))
                .collect();
            let nsv = r
                .models
                .iter()
                .map(|m| m.coef.iter().filter(|c| **c != 0.0).count())
                .collect();
            let union = (0..tr.n)
                .filter(|&i| r.models.iter().any(|m| m.coef[i] != 0.0))
                .count();
            let e = (0..3)
                .map(|o| rmse(&tr, &te, o, &r.models[o], p.gamma))
                .collect();
            (objs, nsv, union, e)
        })
        .collect();
    println!(
        "| solver | wall (s) | CPU (s) | speed-up vs sklearn (wall) | dual objective (out 0 / 1 / 2) | SVs (out 0 / 1 / 2; union) | held-out RMSE (out 0 / 1 / 2) | RMSE vs sklearn |"
    );
    println!("|---|---:|---:|---:|---|---|---|---|");
    for (r, (objs, nsv, union, e)) in rows.iter().zip(&stats) {
        let speed = sk.map_or("–".to_string(), |k| {
            format!("{:.1}×", rows[k].seconds / r.seconds)
        });
        let rel = sk.map_or("–".to_string(), |k| {
            (0..3)
                .map(|o| format!("{:+.2} %", 100.0 * (e[o] / stats[k].3[o] - 1.0)))
                .collect::<Vec<_>>()
                .join(" / ")
        });
        println!(
            "| {} | {:.2} | {:.2} | {} | {:.4} / {:.4} / {:.4} | {} / {} / {}; {} | {:.5} / {:.5} / {:.5} | {} |",
            r.name,
            r.seconds,
            r.cpu_seconds,
            speed,
            objs[0],
            objs[1],
            objs[2],
            nsv[0],
            nsv[1],
            nsv[2],
            union,
            e[0],
            e[1],
            e[2],
            rel
        );
        if let Some(ro) = r.reported_obj {
            eprintln!(
                "  {}: solver-reported objective {:.4} / {:.4} / {:.4}",
                r.name, ro[0], ro[1], ro[2]
            );
        }
    }
}
