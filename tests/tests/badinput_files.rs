//! Bad files on the command line: scenarios (malformed TOML, unknown fields, unreachable targets,
//! values out of range) and model files (truncated, mis-shaped, another format version, NaN
//! weights, wrong dtype). Each is refused by `reach-plant`, `reach-controller simulate` and
//! `reach-controller run` with exit code 2 and a message that names the field or the problem.

#[path = "faults_common.rs"]
mod common;

use std::path::Path;

use common::*;
use reach_shared::model::Model;

const GOOD: &str = "rate_hz = 200\nstart = [0.40, 0.00, -0.20]\n\
    [[move]]\ntarget = [0.45, 0.10, -0.10]\ndamping = 450\ntimeout_s = 0.5\n";

/// (file name, TOML, what stderr must contain).
fn bad_scenarios() -> Vec<(&'static str, String, &'static str)> {
    vec![
        (
            "syntax.toml",
            "rate_hz = 200\nstart = [0.40, 0.00, -0.20\n".into(),
            "malformed scenario",
        ),
        (
            "unknown_top.toml",
            GOOD.replace("rate_hz", "rate_Hz"),
            "rate_Hz",
        ),
        (
            "unknown_move.toml",
            GOOD.replace("damping = 450", "damping = 450\ndampnig = 3"),
            "dampnig",
        ),
        (
            "unreachable.toml",
            GOOD.replace("[0.45, 0.10, -0.10]", "[0.90, 0.00, 0.00]"),
            "move[0].target",
        ),
        (
            "behind.toml",
            GOOD.replace("[0.45, 0.10, -0.10]", "[-0.30, 0.10, 0.00]"),
            "move[0].target",
        ),
        (
            "start.toml",
            GOOD.replace("[0.40, 0.00, -0.20]", "[0.01, 0.00, 0.05]"),
            "start",
        ),
        (
            "nan.toml",
            GOOD.replace("[0.45, 0.10, -0.10]", "[nan, 0.10, -0.10]"),
            "move[0].target[0]",
        ),
        (
            "damping.toml",
            GOOD.replace("damping = 450", "damping = 900"),
            "move[0].damping",
        ),
        (
            "payload.toml",
            GOOD.replace("damping = 450", "damping = 450\npayload_kg = -1"),
            "move[0].payload_kg",
        ),
        (
            "rate.toml",
            GOOD.replace("rate_hz = 200", "rate_hz = 0"),
            "rate_hz",
        ),
        (
            "type.toml",
            GOOD.replace("damping = 450", "damping = \"high\""),
            "damping",
        ),
        (
            "nomoves.toml",
            "start = [0.40, 0.00, -0.20]\n".into(),
            "move",
        ),
        ("missing.toml", GOOD.replace("start", "#start"), "start"),
    ]
}

fn assert_refused(what: &str, o: &std::process::Output, needle: &str) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{what}: exit {}; {err}", o.status);
    assert!(
        err.contains(needle),
        "{what}: stderr does not name {needle:?}:\n{err}"
    );
}

#[test]
fn badinput_scenarios_are_refused_naming_the_field() {
    let _g = serial();
    let (plant, ctrl, _) = bins();
    let dir = TempDir::new("badscen");
    let pfx = prefix("badscen");
    let model = workspace_root().join("models/default.safetensors");
    for (name, text, needle) in bad_scenarios() {
        let p = dir.write(name, &text);
        let log = dir.path(&format!("{name}.csv"));
        let o = output(
            &plant,
            &[
                "--scenario",
                p.to_str().unwrap(),
                "--log",
                log.to_str().unwrap(),
                "--service-prefix",
                &pfx,
            ],
        );
        assert_refused(&format!("reach-plant {name}"), &o, needle);
        let o = output(
            &ctrl,
            &[
                "simulate",
                "--controller",
                "teacher",
                "--scenario",
                p.to_str().unwrap(),
            ],
        );
        assert_refused(&format!("simulate {name}"), &o, needle);
        let o = output(
            &ctrl,
            &[
                "simulate",
                "--controller",
                "rbf",
                "--model",
                model.to_str().unwrap(),
                "--scenario",
                p.to_str().unwrap(),
            ],
        );
        assert_refused(&format!("simulate rbf {name}"), &o, needle);
    }
    let o = output(
        &plant,
        &[
            "--scenario",
            dir.path("absent.toml").to_str().unwrap(),
            "--log",
            dir.path("x.csv").to_str().unwrap(),
        ],
    );
    assert_refused("absent scenario", &o, "absent.toml");
    assert!(leftovers(&pfx).is_empty());
}

fn default_bytes() -> Vec<u8> {
    std::fs::read(workspace_root().join("models/default.safetensors")).unwrap()
}

/// Replaces `from` by `to` (same length) in the safetensors header of `bytes`.
fn patch_header(bytes: &[u8], from: &str, to: &str) -> Vec<u8> {
    assert_eq!(from.len(), to.len());
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header = std::str::from_utf8(&bytes[8..8 + n]).unwrap();
    assert!(header.contains(from), "{from} not in the header");
    let mut out = bytes[..8].to_vec();
    out.extend_from_slice(header.replacen(from, to, 1).as_bytes());
    out.extend_from_slice(&bytes[8 + n..]);
    out
}

/// Safetensors with the SPEC §7 tensors of `params`, but `tweak` may change any of them.
fn custom_model(
    tweak: impl Fn(&mut Vec<(String, safetensors::Dtype, Vec<usize>, Vec<u8>)>),
) -> Vec<u8> {
    use safetensors::Dtype;
    let p = synthetic_params();
    let b = |v: &[f64]| -> Vec<u8> { v.iter().flat_map(|x| x.to_le_bytes()).collect() };
    let n = p.centers.len() / 10;
    let mut t: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = vec![
        ("centers".into(), Dtype::F64, vec![n, 10], b(&p.centers)),
        ("weights".into(), Dtype::F64, vec![n, 3], b(&p.weights)),
        ("bias".into(), Dtype::F64, vec![3], b(&p.bias)),
        ("gamma".into(), Dtype::F64, vec![1], b(&[p.gamma])),
        ("input_mean".into(), Dtype::F64, vec![10], b(&p.input_mean)),
        (
            "input_scale".into(),
            Dtype::F64,
            vec![10],
            b(&p.input_scale),
        ),
        ("output_mean".into(), Dtype::F64, vec![3], b(&p.output_mean)),
        (
            "output_scale".into(),
            Dtype::F64,
            vec![3],
            b(&p.output_scale),
        ),
    ];
    tweak(&mut t);
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = t
        .iter()
        .map(|(name, dt, shape, data)| {
            (
                name.clone(),
                safetensors::tensor::TensorView::new(*dt, shape.clone(), data).unwrap(),
            )
        })
        .collect();
    let meta = [
        ("format".to_string(), "reach-rbf".to_string()),
        ("format_version".to_string(), "1".to_string()),
    ]
    .into_iter()
    .collect();
    safetensors::serialize(views, Some(meta)).unwrap()
}

/// (file name, bytes, what the message must name).
fn bad_models() -> Vec<(&'static str, Vec<u8>, &'static str)> {
    let good = default_bytes();
    let mut nan_weights = Model::from_bytes(&good).unwrap();
    nan_weights.params.weights[7] = f64::NAN;
    let mut inf_center = Model::from_bytes(&good).unwrap();
    inf_center.params.centers[3] = f64::INFINITY;
    let mut bad_gamma = Model::from_bytes(&good).unwrap();
    bad_gamma.params.gamma = -1.0;
    let mut zero_scale = Model::from_bytes(&good).unwrap();
    zero_scale.params.input_scale[4] = 0.0;
    let mut arm = Model::from_bytes(&good).unwrap();
    arm.params.frame = reach_shared::rbf::InputFrame::Arm;
    // The shipped model's own version (1 for a world-frame model, 2 for an arm-frame one).
    let version = Model::from_bytes(&good).unwrap().metadata["format_version"].clone();
    let version_pat = format!("\"format_version\":\"{version}\"");
    vec![
        ("empty.safetensors", Vec::new(), "truncated or corrupt"),
        (
            "tiny.safetensors",
            good[..5].to_vec(),
            "truncated or corrupt",
        ),
        (
            "header_cut.safetensors",
            good[..200].to_vec(),
            "truncated or corrupt",
        ),
        (
            "half.safetensors",
            good[..good.len() / 2].to_vec(),
            "truncated or corrupt",
        ),
        (
            "last_byte.safetensors",
            good[..good.len() - 1].to_vec(),
            "truncated or corrupt",
        ),
        (
            "version.safetensors",
            patch_header(&good, &version_pat, "\"format_version\":\"7\""),
            "format version \"7\"",
        ),
        (
            "no_version.safetensors",
            patch_header(&good, "\"format_version\"", "\"format_versiom\""),
            "no format_version",
        ),
        (
            "nan_weights.safetensors",
            nan_weights.to_bytes(),
            "`weights` holds a NaN or Inf at element 7",
        ),
        (
            "inf_center.safetensors",
            inf_center.to_bytes(),
            "`centers` holds a NaN or Inf at element 3",
        ),
        ("gamma.safetensors", bad_gamma.to_bytes(), "`gamma`"),
        (
            "frame.safetensors",
            patch_header(
                &arm.to_bytes(),
                "\"input_frame\":\"arm\"",
                "\"input_frame\":\"xyz\"",
            ),
            "`input_frame` is invalid: \"xyz\"",
        ),
        ("scale.safetensors", zero_scale.to_bytes(), "`input_scale`"),
        (
            "centers_shape.safetensors",
            custom_model(|t| {
                let n = t[0].2[0];
                t[0].2 = vec![n * 10 / 5, 5];
            }),
            "`centers` has shape",
        ),
        (
            "weights_shape.safetensors",
            custom_model(|t| {
                let n = t[1].2[0];
                t[1].2 = vec![n * 3 / 2, 2];
            }),
            "`weights` has shape",
        ),
        (
            "weights_rows.safetensors",
            custom_model(|t| {
                t[1].2[0] -= 1;
                let len = t[1].3.len() - 24;
                t[1].3.truncate(len);
            }),
            "`weights` has shape",
        ),
        (
            "bias_shape.safetensors",
            custom_model(|t| {
                t[2].2 = vec![1, 3];
            }),
            "`bias` has shape",
        ),
        (
            "missing.safetensors",
            custom_model(|t| {
                t.remove(4);
            }),
            "`input_mean` is missing",
        ),
        (
            "dtype.safetensors",
            custom_model(|t| {
                t[3] = (
                    "gamma".into(),
                    safetensors::Dtype::F32,
                    vec![1],
                    0.3f32.to_le_bytes().to_vec(),
                );
            }),
            "`gamma` has dtype F32",
        ),
    ]
}

#[test]
fn badinput_model_files_are_refused_with_exit_2_naming_the_problem() {
    let _g = serial();
    let (_, ctrl, _) = bins();
    let dir = TempDir::new("badmodel");
    let pfx = prefix("badmodel");
    let scen = dir.write("ok.toml", GOOD);
    for (name, bytes, needle) in bad_models() {
        // The loader itself.
        match Model::from_bytes(&bytes) {
            Ok(_) => panic!("{name} was accepted"),
            Err(e) => assert!(e.to_string().contains(needle), "{name}: {e}"),
        }
        let p = dir.path(name);
        std::fs::write(&p, &bytes).unwrap();
        let ps = p.to_str().unwrap();
        let o = output(
            &ctrl,
            &[
                "simulate",
                "--controller",
                "rbf",
                "--model",
                ps,
                "--scenario",
                scen.to_str().unwrap(),
            ],
        );
        assert_refused(&format!("simulate {name}"), &o, needle);
        let o = output(
            &ctrl,
            &[
                "run",
                "--controller",
                "rbf",
                "--model",
                ps,
                "--service-prefix",
                &pfx,
            ],
        );
        assert_refused(&format!("run {name}"), &o, needle);
    }
    let absent = dir.path("absent.safetensors");
    let o = output(
        &ctrl,
        &[
            "run",
            "--controller",
            "rbf",
            "--model",
            absent.to_str().unwrap(),
            "--service-prefix",
            &pfx,
        ],
    );
    assert_refused("absent model", &o, "absent.safetensors");
    let o = output(
        &ctrl,
        &["run", "--controller", "rbf", "--service-prefix", &pfx],
    );
    assert_refused("no model", &o, "--model");
    // The good model still loads (the test's edits are what is wrong).
    assert!(Model::from_bytes(&default_bytes()).is_ok());
    assert!(Path::new(&workspace_root().join("models/default.safetensors")).exists());
    assert!(leftovers(&pfx).is_empty());
}
