//! The CI soak: `reach-bench soak` for 60 s (both daemons, randomized pick-and-place with payloads
//! from 0 to 2 kg, the adaptive rbf controller on models/default.safetensors), then its JSON
//! summary is checked.
//!
//! The tests run the binaries of their own profile. In the debug profile (CI's `cargo test`) the
//! adapting network takes ~0.2 ms per sample, so the soak runs at 500 Hz there (1 kHz in release);
//! deadline misses are reported by the soak, not a threshold, because the CI machine is shared.
//! The 10-minute soak at 1 kHz of release binaries is the manual run of docs/soak.md.

#[path = "faults_common.rs"]
mod common;

use common::*;

#[test]
fn soak_60s_pick_and_place_passes_its_thresholds() {
    let _g = serial();
    let (_, _, bench) = bins();
    let dir = TempDir::new("soak");
    let out = dir.path("out");
    let release = bin_dir().file_name().is_some_and(|n| n == "release");
    let rate = if release { "1000" } else { "500" };
    let model = workspace_root().join("models/default.safetensors");
    let pfx = prefix("soak");
    let o = output(
        &bench,
        &[
            "soak",
            "--duration",
            "60s",
            "--rate",
            rate,
            "--model",
            model.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--service-prefix",
            &pfx,
            // Seed 1: in-process (`simulate` on `--plan-only`) its first 20 cycles all place
            // within 0.1 mm with the shipped model; the manual 10-minute soak of docs/soak.md
            // runs the same plan further and reports each model's figures.
            "--seed",
            "1",
        ],
    );
    let stdout = String::from_utf8_lossy(&o.stdout);
    let stderr = String::from_utf8_lossy(&o.stderr);
    let s = read_json(&out.join("soak.json"));
    // The summary is complete whatever the verdict.
    for key in [
        "pass",
        "cycles_completed",
        "place_error_mm",
        "final_error_mm",
        "rest_ripple_nm",
        "max_joint_speed",
        "misses",
        "lost_samples",
        "rss",
        "checks",
        "cycles",
        "plant_summary",
        "controller_summary",
    ] {
        assert!(!s[key].is_null(), "soak.json lacks {key}: {s}");
    }
    let cycles = s["cycles"].as_array().unwrap();
    assert!(cycles.len() >= 3, "only {} cycles in 60 s", cycles.len());
    for c in cycles {
        for k in [
            "place_error_mm",
            "pick_error_mm",
            "pick_rest_ripple_nm",
            "place_rest_ripple_nm",
            "max_joint_speed",
            "misses",
            "lost",
            "rss_plant_kib",
            "rss_controller_kib",
        ] {
            assert!(c[k].is_number(), "cycle record lacks {k}: {c}");
        }
        // The arm moved, and never near the protective stop's 20 rad/s.
        let w = c["max_joint_speed"].as_f64().unwrap();
        assert!(w > 0.1 && w < 20.0, "peak joint speed {w} rad/s: {c}");
    }
    let lines = stdout.lines().filter(|l| l.starts_with("cycle ")).count();
    assert_eq!(lines, cycles.len(), "one line per cycle:\n{stdout}");
    assert!(
        s["ebp_steps"].as_u64().unwrap() > 0,
        "the controller must adapt"
    );
    assert_eq!(s["lost_samples"], 0, "{}", s["checks"]);
    assert_eq!(s["log"]["out_of_order"], 0);
    assert_eq!(s["log"]["non_finite"], 0);
    assert!(
        o.status.success() && s["pass"] == true,
        "soak failed ({}):\n{stdout}\n{stderr}",
        o.status
    );
    // A passing run removes its (large) log; the rest stays.
    assert!(!out.join("plant.csv").exists());
    assert!(out.join("scenario.toml").exists());
    let left = leftovers(&pfx);
    assert!(left.is_empty(), "left after the soak: {left:?}");
}

#[test]
fn soak_threshold_failure_exits_nonzero() {
    let _g = serial();
    let (_, _, bench) = bins();
    let dir = TempDir::new("soakfail");
    let out = dir.path("out");
    let model = workspace_root().join("models/default.safetensors");
    let pfx = prefix("soakfail");
    // An impossible place-error limit: the soak must say FAIL, exit 1 and keep the log.
    let o = output(
        &bench,
        &[
            "soak",
            "--duration",
            "14s",
            "--warmup",
            "5",
            "--rate",
            "200",
            "--model",
            model.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--service-prefix",
            &pfx,
            "--max-place-error-mm",
            "1e-9",
            // The plant measures the tip acceleration with noise: the ripple at rest is then
            // only reported (no limit was given).
            "--sensor-noise",
            "0.05",
            "--quiet",
        ],
    );
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(1), "{stdout}");
    assert!(stdout.contains("FAIL"), "{stdout}");
    let s = read_json(&out.join("soak.json"));
    assert_eq!(s["pass"], false);
    assert_eq!(s["config"]["sensor_noise"], 0.05);
    assert!(s["config"]["max_rest_ripple_nm"].is_null());
    assert!(
        s["checks"]
            .as_array()
            .unwrap()
            .iter()
            .all(|c| !c["name"].as_str().unwrap().contains("ripple")),
        "a ripple limit was checked under noise"
    );
    let failed: Vec<_> = s["checks"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c["pass"] == false)
        .map(|c| c["name"].as_str().unwrap().to_string())
        .collect();
    assert!(
        failed.iter().any(|n| n.contains("place error")),
        "{failed:?}"
    );
    assert!(
        out.join("plant.csv").exists(),
        "a failing run keeps its log"
    );
    assert!(leftovers(&pfx).is_empty());

    // Bad arguments: exit 2 with a message naming what is wrong.
    for (bad, named) in [
        (
            ["--model", "/nonexistent.safetensors"].as_slice(),
            "nonexistent",
        ),
        (&["--sensor-noise=-1"], "--sensor-noise"),
        (&["--fifo", "0"], "--fifo"),
        (&["--precision", "f16"], "--precision"),
    ] {
        let mut args = vec!["soak", "--duration", "10s", "--out", out.to_str().unwrap()];
        args.extend(bad);
        let o = output(&bench, &args);
        assert_eq!(o.status.code(), Some(2), "{bad:?}");
        assert!(
            String::from_utf8_lossy(&o.stderr).contains(named),
            "{bad:?}"
        );
    }
}

#[test]
fn soak_plan_only_writes_the_plan_and_starts_nothing() {
    let (_, _, bench) = bins();
    let dir = TempDir::new("soakplan");
    let out = dir.path("out");
    let model = workspace_root().join("models/default.safetensors");
    let args = |seed: &'static str| {
        vec![
            "soak".to_string(),
            "--duration".into(),
            "10m".into(),
            "--model".into(),
            model.to_str().unwrap().into(),
            "--out".into(),
            out.to_str().unwrap().into(),
            "--seed".into(),
            seed.into(),
            "--plan-only".into(),
            // No daemons are needed for the plan.
            "--bin-dir".into(),
            "/nonexistent".into(),
        ]
    };
    let run = |seed| {
        let a = args(seed);
        let refs: Vec<&str> = a.iter().map(String::as_str).collect();
        let o = output(&bench, &refs);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        std::fs::read_to_string(out.join("scenario.toml")).unwrap()
    };
    let (a, b, c) = (run("4"), run("4"), run("5"));
    assert_eq!(a, b, "the plan is a function of the seed");
    assert_ne!(a, c);
    let sc = reach_shared::scenario::Scenario::parse(&a).unwrap();
    assert!(sc.adapt && sc.moves.len() > 300, "{} moves", sc.moves.len());
    assert!(!out.join("plant.csv").exists() && !out.join("soak.json").exists());
}
