//! Times `fit_one` on one output, or `fit_three` (argument `three`), on the
//! synthetic arm data: a profiling harness.
//!
//! `cargo run --release -p reach-svr --example profile_one -- [n] [noise] [output|three] [shrinking 0|1] [cache_mb] [max_iter]`
use std::time::Instant;

fn main() {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let n: usize = a.first().map_or(2000, |s| s.parse().expect("n"));
    let noise: f64 = a.get(1).map_or(0.003, |s| s.parse().expect("noise"));
    let which = a.get(2).map_or("0", |s| s.as_str());
    let shrinking = a.get(3).is_none_or(|s| s != "0");
    let cache_mb = a.get(4).map_or(1024, |s| s.parse().expect("cache_mb"));
    let max_iter = a
        .get(5)
        .map_or(10_000_000, |s| s.parse().expect("max_iter"));
    let ds = reach_svr::synth::arm_like(n, 10, 1, noise);
    let p = reach_svr::SvrParams {
        shrinking,
        cache_mb,
        max_iter,
        ..Default::default()
    };
    let t0 = Instant::now();
    if which == "three" {
        let f = reach_svr::fit_three(&ds.x, ds.d, ds.ys(), &p);
        let dt = t0.elapsed().as_secs_f64();
        let it: Vec<usize> = f.per_output.iter().map(|s| s.iterations).collect();
        println!(
            "n {n} noise {noise} fit_three: {dt:.3} s, iterations {it:?}, union SVs {}, cache {:?}",
            f.support.len(),
            f.cache
        );
        return;
    }
    let o: usize = which.parse().expect("output");
    let s = reach_svr::fit_one(&ds.x, ds.d, &ds.y[o], &p);
    let dt = t0.elapsed().as_secs_f64();
    println!(
        "n {n} noise {noise} output {o}: {dt:.3} s, {} iterations ({:.2} us/iter), {} SVs, obj {:.6}, bias {:.6}",
        s.iterations,
        dt * 1e6 / s.iterations.max(1) as f64,
        s.support().len(),
        s.dual_objective,
        s.bias
    );
}
