//! `reach-controller train` gives the same model file, byte for byte, for a seed, whatever the
//! thread count (a small recipe; the shipped model is rebuilt by the same code path), also with
//! the start pool of `--starts`, the per-row tubes of `--epsilon-end` and the fixed output
//! normalisation of `--output-scale base`, the per-joint tubes of `--epsilon-nm`, the DAgger
//! moves' EBP rate of `--dagger-eta`, the axis moves of `--dagger-axis`, the release moves of
//! `--dagger-release`, the teacher's cross rows of `--base-cross`, the nearer cross moves of
//! `--cross-rho`, the near band's moves of `--dagger-near` and the teacher's starts near the
//! yaw axis of `--axis-starts`.

#[path = "faults_common.rs"]
mod common;

use std::path::Path;
use std::process::Command;

/// `train` on a small recipe (`rounds` DAgger rounds, `extra` flags) into `out`; returns the
/// model file's bytes. `threads` sets `RAYON_NUM_THREADS` (None: the default).
fn train_small(
    controller: &Path,
    out: &Path,
    threads: Option<&str>,
    rounds: &str,
    extra: &[&str],
) -> Vec<u8> {
    let mut cmd = Command::new(controller);
    if let Some(t) = threads {
        cmd.env("RAYON_NUM_THREADS", t);
    }
    let st = cmd
        .args([
            "train",
            "--quiet",
            "--validate",
            "0",
            "--samples",
            "4000",
            "--stride",
            "5",
            "--train-size",
            "600",
            "--dagger-rounds",
            rounds,
            "--dagger-moves",
            "6",
            "--dagger-long",
            "2",
            // The recipe's 200 loaded, adapting moves per round were most of this test's
            // time; two keep that path in the check.
            "--dagger-payload",
            "2",
            // The same for the recipe's 200 moves across the yaw axis per round: 20 keep the
            // path (and `--cross-rho`'s effect on it) at about half a run's time.
            "--dagger-cross",
            "20",
            "--seed",
            "3",
        ])
        .args(extra)
        // The default recipe's 1000 axis-start rows would take the whole base third of these
        // 600-row fits (200 rows) and leave no room for its cross rows: 60 of them leave 140.
        .args(unless_given(
            extra,
            "--axis-starts",
            &["--axis-starts", "60"],
        ))
        // The default recipe keeps the best fit on 1300 selection moves per fit; these small
        // runs keep their last fit unless a test asks for the selection itself.
        .args(unless_given(
            extra,
            "--keep-best",
            &["--keep-best", "0", "--keep-best-cross", "0"],
        ))
        .arg("--out")
        .arg(out)
        .output()
        .expect("running reach-controller train");
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    std::fs::read(out).unwrap()
}

/// `defaults`, unless the test's own flags already give `flag`.
fn unless_given<'a>(extra: &[&str], flag: &str, defaults: &'a [&'a str]) -> &'a [&'a str] {
    if extra.contains(&flag) { &[] } else { defaults }
}

#[test]
fn train_is_bit_for_bit_repeatable_across_thread_counts() {
    let (_, controller, _) = common::bins();
    let dir = std::env::temp_dir().join(format!("reach-train-det-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let run = |threads: &str, name: &str, extra: &[&str]| {
        train_small(&controller, &dir.join(name), Some(threads), "1", extra)
    };
    let a = run("1", "a.safetensors", &[]);
    let b = run("2", "b.safetensors", &[]);
    assert!(a.len() > 1000);
    assert!(a == b, "the model differs between 1 and 2 threads");
    // The same with the study options: rows from the start pool (`--starts`) and a narrower
    // tube for the rows near the end of a move (`--epsilon-end`), the base data's output
    // normalisation for every fit (`--output-scale base`).
    for (flag, value) in [
        ("--starts", "100"),
        ("--epsilon-end", "0.002"),
        ("--output-scale", "base"),
        ("--epsilon-nm", "0.3,0.3,0.05"),
        // The recipe's tubes in Nm narrowed near the end of a move.
        ("--end-tube", "0.5"),
        // A larger box for the rows near the end of a move.
        ("--end-c", "1000"),
        // The loaded DAgger moves adapting at the rate of the models up to R8 instead of the
        // recipe's (the service's) rate.
        ("--dagger-eta", "1.25e-4"),
        // Long moves from rest near the yaw axis.
        ("--dagger-axis", "2"),
        // The uniform draw of visited states instead of the recipe's spread draw.
        ("--dagger-spread", "0"),
        // Rows from the teacher's own moves across the yaw axis in every fit's base part.
        ("--base-cross", "50"),
        // The recipe's moves across the yaw axis (its DAgger cross moves and its cross pool)
        // drawn with their line nearer the axis.
        ("--cross-rho", "0.08"),
        // Moves whose line passes the axis just beyond the cross moves' band (0.15–0.25 m).
        ("--dagger-near", "4"),
        // Fewer rows from the teacher's first 0.2 s of moves from rest near the yaw axis
        // than these runs' 60 (the shipped recipe: 1000).
        ("--axis-starts", "20"),
    ] {
        let one = run("1", "one.safetensors", &[flag, value]);
        let two = run("2", "two.safetensors", &[flag, value]);
        assert!(
            one == two,
            "with {flag} the model differs between 1 and 2 threads"
        );
        assert!(one != a, "{flag} changed nothing");
    }
    // The loaded DAgger moves going on with a release (`--dagger-release`, a switch).
    let one = run("1", "one.safetensors", &["--dagger-release"]);
    let two = run("2", "two.safetensors", &["--dagger-release"]);
    assert!(
        one == two,
        "with --dagger-release the model differs between 1 and 2 threads"
    );
    assert!(one != a, "--dagger-release changed nothing");
    // The recipe's own DAgger rate given as a flag writes the default's bytes (the shipped model
    // was written that way before 6e-5 became the recipe's rate).
    let same = run("2", "same.safetensors", &["--dagger-eta", "6e-5"]);
    assert!(
        same == a,
        "--dagger-eta 6e-5 (the recipe's rate) changed the model"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--save-rounds DIR` writes the model of every fit, and round K holds the bytes of a recipe of
/// K rounds: one long run gives the study of the round count (docs/learning.md).
#[test]
fn save_rounds_writes_what_fewer_rounds_would() {
    let (_, controller, _) = common::bins();
    let dir = std::env::temp_dir().join(format!("reach-train-rounds-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let run = |rounds: &str, name: &str, extra: &[&str]| {
        train_small(&controller, &dir.join(name), None, rounds, extra)
    };
    let saved = dir.join("rounds");
    let two = run(
        "2",
        "two.safetensors",
        &["--save-rounds", saved.to_str().unwrap()],
    );
    let round = |k: usize| std::fs::read(saved.join(format!("round-{k}.safetensors"))).unwrap();
    assert!(round(2) == two, "round 2 differs from the run's model");
    assert!(
        round(1) == run("1", "one.safetensors", &[]),
        "round 1 differs from a 1-round run"
    );
    assert!(
        round(0) == run("0", "zero.safetensors", &[]),
        "round 0 differs from the base fit"
    );
    assert!(round(0) != round(1) && round(1) != two);
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--keep-best K --keep-best-cross X` screens every fit on K seeded moves from rest and X of
/// the cross set, the recipe's own (seed + 7000), and writes the best of them byte for byte:
/// fewest arms lost, then most moves that meet every per-move goal, then the earliest fit.
/// Checked against `validate` of both sets on each saved round.
#[test]
fn keep_best_writes_the_best_screened_fit() {
    let (_, controller, _) = common::bins();
    let dir = std::env::temp_dir().join(format!("reach-train-best-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let saved = dir.join("rounds");
    let kept = train_small(
        &controller,
        &dir.join("kept.safetensors"),
        None,
        "2",
        &[
            "--keep-best",
            "12",
            "--keep-best-cross",
            "4",
            "--save-rounds",
            saved.to_str().unwrap(),
        ],
    );
    let round = |k: usize| saved.join(format!("round-{k}.safetensors"));
    // The small recipe's seed is 3: the selection moves are `validate --seed 7003` of the
    // random set and of the cross set.
    let set = |k: usize, set: &str, moves: &str| {
        let out = Command::new(&controller)
            .args(["validate", "--seed", "7003", "--json", "--set", set])
            .args(["--moves", moves, "--model"])
            .arg(round(k))
            .output()
            .expect("running reach-controller validate");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let s = &v["summary"];
        let n = |f: &str| s[f].as_u64().unwrap_or_else(|| panic!("summary.{f}"));
        (n("lost"), n("moves") - n("every_goal_met"))
    };
    let score = |k: usize| {
        let (r, x) = (set(k, "random", "12"), set(k, "cross", "4"));
        (r.0 + x.0, r.1 + x.1)
    };
    let scores: Vec<_> = (0..=2).map(score).collect();
    // The first of the smallest (lost, missed): `min_by_key` keeps the first of equal keys.
    let best = (0..=2).min_by_key(|&k| scores[k]).unwrap();
    assert!(
        kept == std::fs::read(round(best)).unwrap(),
        "the model is not fit {best}, the best of {scores:?} (lost, missed)"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
