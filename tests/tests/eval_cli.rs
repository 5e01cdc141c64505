//! `reach-controller eval`: the shipped model's torque error by kind of state on fresh teacher
//! data, and a clear error for a missing data file.

#[path = "faults_common.rs"]
mod common;

use std::path::Path;
use std::process::Command;

#[test]
fn eval_reports_the_error_by_kind_of_state() {
    let (_, controller, _) = common::bins();
    let dir = std::env::temp_dir().join(format!("reach-eval-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let data = dir.join("fresh.bin");
    let st = Command::new(&controller)
        .args(["generate", "--quiet", "--samples", "5000", "--seed", "99"])
        .args(["--stride", "25", "--fresh-start", "1", "--out"])
        .arg(&data)
        .output()
        .expect("running reach-controller generate");
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let model = common::workspace_root().join("models/default.safetensors");
    let eval = |data: &Path| {
        Command::new(&controller)
            .args(["eval", "--json", "--model"])
            .arg(&model)
            .arg("--data")
            .arg(data)
            .output()
            .expect("running reach-controller eval")
    };
    let out = eval(&data);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    let classes = v["classes"].as_array().expect("classes");
    assert_eq!(classes.len(), 7);
    let rows = |k: usize| classes[k]["rows"].as_u64().unwrap();
    let rmse = |k: usize, j: usize| classes[k]["rmse"][j].as_f64().unwrap();
    assert_eq!(rows(0), 5_000, "'all' holds every row");
    // Rest starts are a subset of the states near a start; at rest on target of near the end.
    assert!(rows(1) > 0 && rows(1) <= rows(2));
    assert!(rows(6) > 0 && rows(6) <= rows(5));
    for j in 0..3 {
        // The shipped model: a few Nm overall, well below 1 Nm mid-move and at rest on the
        // target, where it is fitted to within a few tenths (docs/learning.md).
        assert!(
            rmse(0, j) > 0.0 && rmse(0, j) < 5.0,
            "all, joint {j}: {}",
            rmse(0, j)
        );
        assert!(rmse(4, j) < 1.0, "mid-move, joint {j}: {}", rmse(4, j));
        assert!(rmse(6, j) < 0.5, "at rest, joint {j}: {}", rmse(6, j));
        // The move starts are the hard part: worse than mid-move on every joint.
        assert!(rmse(1, j) > rmse(4, j), "joint {j}");
    }
    assert!(v["tube_nm"][1].as_f64().unwrap() > 0.0);

    let missing = dir.join("nope.bin");
    let out = eval(&missing);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("nope.bin"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
