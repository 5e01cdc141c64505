//! The SPEC §7 formats: strict scenario parsing, exact log round trip, model file checks.

use reach_shared::log::{self, LogRow};
use reach_shared::model::{Model, ModelError};
use reach_shared::rbf::{InputFrame, RbfParams, YawScale};
use reach_shared::scenario::Scenario;

const GOOD: &str = r#"
rate_hz = 1000
start = [0.30, -0.20, -0.30]
adapt = true

[[move]]
target = [0.45, 0.25, 0.10]
damping = 450
payload_kg = 0.0
switch_within_m = 0.0
timeout_s = 6.0
"#;

fn err(text: &str) -> String {
    Scenario::parse(text).unwrap_err().to_string()
}

#[test]
fn the_spec_example_parses() {
    let s = Scenario::parse(GOOD).unwrap();
    assert_eq!(s.rate_hz, 1000.0);
    assert!(s.adapt);
    assert_eq!(s.moves.len(), 1);
    assert_eq!(s.moves[0].target, [0.45, 0.25, 0.10]);
    // And it writes back to the same scenario.
    assert_eq!(Scenario::parse(&s.to_toml()).unwrap(), s);
}

#[test]
fn unknown_keys_are_refused_by_name() {
    let e = err(&GOOD.replace("adapt = true", "adapt = true\nspeed = 3"));
    assert!(e.contains("unknown field `speed`"), "{e}");
    let e = err(&GOOD.replace("damping = 450", "damping = 450\ndamp = 1"));
    assert!(e.contains("unknown field `damp`"), "{e}");
}

#[test]
fn targets_outside_the_workspace_are_refused() {
    let e = err(&GOOD.replace("[0.45, 0.25, 0.10]", "[0.9, 0.0, 0.0]"));
    assert!(
        e.contains("move[0].target") && e.contains("farther than 0.75"),
        "{e}"
    );
    let e = err(&GOOD.replace("[0.45, 0.25, 0.10]", "[-0.3, 0.2, 0.0]"));
    assert!(
        e.contains("move[0].target") && e.contains("x <= 0.05"),
        "{e}"
    );
    let e = err(&GOOD.replace("[0.45, 0.25, 0.10]", "[0.06, 0.0, 0.5]"));
    assert!(e.contains("move[0].target") && e.contains("z axis"), "{e}");
    let e = err(&GOOD.replace("[0.30, -0.20, -0.30]", "[0.1, 0.0, 0.1]"));
    assert!(
        e.contains("`start`") && e.contains("nearer than 0.2"),
        "{e}"
    );
}

#[test]
fn damping_outside_its_range_is_refused() {
    let e = err(&GOOD.replace("damping = 450", "damping = 900"));
    assert!(
        e.contains("move[0].damping") && e.contains("[450, 850]"),
        "{e}"
    );
    let e = err(&GOOD.replace("damping = 450", "damping = 449.9"));
    assert!(e.contains("move[0].damping"), "{e}");
}

#[test]
fn nan_is_refused() {
    let e = err(&GOOD.replace("[0.45, 0.25, 0.10]", "[0.45, nan, 0.10]"));
    assert!(e.contains("move[0].target[1]") && e.contains("NaN"), "{e}");
    let e = err(&GOOD.replace("damping = 450", "damping = nan"));
    assert!(e.contains("move[0].damping"), "{e}");
    let e = err(&GOOD.replace("payload_kg = 0.0", "payload_kg = inf"));
    assert!(e.contains("move[0].payload_kg"), "{e}");
}

#[test]
fn an_empty_move_list_is_refused() {
    let text = GOOD.split("[[move]]").next().unwrap();
    let e = err(text);
    assert!(e.contains("`move`") && e.contains("empty"), "{e}");
}

#[test]
fn malformed_toml_is_refused_with_its_line() {
    let e = err("rate_hz = \nstart = [1,2");
    assert!(e.starts_with("malformed scenario"), "{e}");
    let e = err(&GOOD.replace("damping = 450", "damping = \"fast\""));
    assert!(e.contains("damping"), "{e}");
}

#[test]
fn log_rows_read_back_exactly() {
    let row = LogRow {
        t: 0.001,
        move_index: 2,
        q: [0.1, -1.0 / 3.0, std::f64::consts::PI],
        qd: [1e-300, -0.0, 123456.789],
        tau: [80.0, -80.0, 1.0 / 7.0],
        tip: [0.3, 0.2, 0.1],
        tip_vel: [5e-324, 2.0f64.sqrt(), -1.5],
        target: [0.45, 0.25, 0.10],
        damping: 450.0,
        payload: 1.0,
    };
    let mut buf = Vec::new();
    {
        let mut w = log::LogWriter::new(&mut buf).unwrap();
        w.write(&row).unwrap();
        w.write(&row).unwrap();
        w.flush().unwrap();
    }
    let text = String::from_utf8(buf.clone()).unwrap();
    assert!(text.starts_with(log::HEADER));
    let back = log::read(std::io::Cursor::new(buf)).unwrap();
    assert_eq!(back.len(), 2);
    let bits = |r: &LogRow| -> Vec<u64> {
        let mut v = vec![r.t.to_bits(), r.damping.to_bits(), r.payload.to_bits()];
        for a in [r.q, r.qd, r.tau, r.tip, r.tip_vel, r.target] {
            v.extend(a.iter().map(|x| x.to_bits()));
        }
        v
    };
    assert_eq!(bits(&back[0]), bits(&row));
    assert_eq!(back[0].move_index, 2);
}

fn tiny_model() -> Model {
    Model {
        params: RbfParams {
            centers: (0..20).map(|i| i as f64 * 0.1).collect(),
            weights: vec![0.5, -0.5, 0.25, 1.0, 2.0, 3.0],
            bias: [0.1, 0.2, 0.3],
            gamma: 0.1,
            input_mean: [0.0; 10],
            input_scale: [1.0; 10],
            output_mean: [0.0; 3],
            output_scale: [10.0; 3],
            frame: Default::default(),
            yaw_scale: None,
        },
        metadata: Default::default(),
    }
}

#[test]
fn model_round_trips() {
    let m = tiny_model();
    let back = Model::from_bytes(&m.to_bytes()).unwrap();
    assert_eq!(back.params, m.params);
    assert_eq!(back.metadata.get("format_version").unwrap(), "1");
}

#[test]
fn corrupt_models_are_refused_with_the_problem_named() {
    let bytes = tiny_model().to_bytes();
    // Truncated.
    let e = Model::from_bytes(&bytes[..bytes.len() - 10]).unwrap_err();
    assert!(matches!(e, ModelError::Corrupt(_)), "{e}");
    let e = Model::from_bytes(&bytes[..5]).unwrap_err();
    assert!(matches!(e, ModelError::Corrupt(_)), "{e}");
    // Another version.
    let mut m = tiny_model();
    m.metadata.insert("x".into(), "y".into());
    let mut other = m.to_bytes();
    let pat = b"\"format_version\":\"1\"";
    let at = other
        .windows(pat.len())
        .position(|w| w == pat)
        .expect("the header names the version");
    other[at + pat.len() - 2] = b'9';
    let e = Model::from_bytes(&other).unwrap_err();
    assert!(e.to_string().contains("version \"9\""), "{e}");
    // NaN weights.
    let mut m = tiny_model();
    m.params.weights[3] = f64::NAN;
    let e = Model::from_bytes(&m.to_bytes()).unwrap_err();
    assert!(
        e.to_string().contains("`weights`") && e.to_string().contains("NaN"),
        "{e}"
    );
    // Mis-shaped: weights of another N.
    let mut m = tiny_model();
    m.params.weights.extend([0.0; 3]);
    let e = Model::from_bytes(&m.to_bytes()).unwrap_err();
    assert!(e.to_string().contains("`weights` has shape [3, 3]"), "{e}");
}

#[test]
fn model_bytes_do_not_depend_on_metadata_order() {
    let mut a = tiny_model();
    let mut b = tiny_model();
    let keys: Vec<String> = (0..20).map(|i| format!("key{i}")).collect();
    for k in &keys {
        a.metadata.insert(k.clone(), k.to_uppercase());
    }
    for k in keys.iter().rev() {
        b.metadata.insert(k.clone(), k.to_uppercase());
    }
    assert_eq!(a.to_bytes(), b.to_bytes());
}

/// `bytes` with the first `from` replaced by `to` (same length, so the header stays valid).
fn patched(bytes: &[u8], from: &str, to: &str) -> Vec<u8> {
    assert_eq!(from.len(), to.len());
    let at = bytes
        .windows(from.len())
        .position(|w| w == from.as_bytes())
        .unwrap_or_else(|| panic!("the header holds {from}"));
    let mut out = bytes.to_vec();
    out[at..at + to.len()].copy_from_slice(to.as_bytes());
    out
}

#[test]
fn a_world_frame_model_is_written_as_version_1_and_an_arm_frame_one_as_version_2() {
    let world = Model::from_bytes(&tiny_model().to_bytes()).unwrap();
    assert_eq!(world.params.frame, InputFrame::World);
    assert!(!world.metadata.contains_key("input_frame"));
    // A stale key cannot contradict the frame: the writer follows the parameters.
    let mut m = tiny_model();
    m.metadata.insert("input_frame".into(), "arm".into());
    assert_eq!(m.to_bytes(), tiny_model().to_bytes());

    let mut arm = tiny_model();
    arm.params.frame = InputFrame::Arm;
    let back = Model::from_bytes(&arm.to_bytes()).unwrap();
    assert_eq!(back.params, arm.params);
    assert_eq!(back.metadata.get("format_version").unwrap(), "2");
    assert_eq!(back.metadata.get("input_frame").unwrap(), "arm");
}

#[test]
fn a_bad_input_frame_is_refused_by_name() {
    let mut arm = tiny_model();
    arm.params.frame = InputFrame::Arm;
    let bytes = arm.to_bytes();
    let msg = |b: &[u8]| Model::from_bytes(b).unwrap_err().to_string();
    let e = msg(&patched(
        &bytes,
        "\"input_frame\":\"arm\"",
        "\"input_frame\":\"xyz\"",
    ));
    assert!(e.contains("`input_frame`") && e.contains("\"xyz\""), "{e}");
    let e = msg(&patched(&bytes, "\"input_frame\"", "\"input_framz\""));
    assert!(e.contains("`input_frame`") && e.contains("missing"), "{e}");
    // A version-1 file is world-frame by definition.
    let e = msg(&patched(
        &bytes,
        "\"format_version\":\"2\"",
        "\"format_version\":\"1\"",
    ));
    assert!(
        e.contains("`input_frame`") && e.contains("version 1"),
        "{e}"
    );
}

#[test]
fn a_yaw_scaled_model_is_written_as_version_3_and_a_bad_scale_is_refused_by_name() {
    let mut y = tiny_model();
    y.params.frame = InputFrame::Arm;
    y.params.yaw_scale = Some(YawScale::with_power(0.5));
    // A stale key cannot contradict the parameters: the writer follows them.
    let mut stale = tiny_model();
    stale
        .metadata
        .insert("yaw_scale".into(), "1,0.02,0.5".into());
    assert_eq!(stale.to_bytes(), tiny_model().to_bytes());
    let bytes = y.to_bytes();
    let back = Model::from_bytes(&bytes).unwrap();
    assert_eq!(back.params, y.params);
    assert_eq!(back.metadata.get("format_version").unwrap(), "3");
    assert_eq!(back.metadata.get("yaw_scale").unwrap(), "0.5,0.02,0.5");
    let msg = |b: &[u8]| Model::from_bytes(b).unwrap_err().to_string();
    let named = |e: &str, what: &str| e.contains("`yaw_scale`") && e.contains(what);
    // Missing in a version-3 file, present in a version-2 one.
    let e = msg(&patched(&bytes, "\"yaw_scale\"", "\"yaw_scalz\""));
    assert!(named(&e, "missing"), "{e}");
    let e = msg(&patched(
        &bytes,
        "\"format_version\":\"3\"",
        "\"format_version\":\"2\"",
    ));
    assert!(named(&e, "version 2"), "{e}");
    // Not three numbers, and a power out of range.
    let e = msg(&patched(&bytes, "0.5,0.02,0.5", "0.5,0.02;0.5"));
    assert!(named(&e, "three numbers"), "{e}");
    let e = msg(&patched(&bytes, "0.5,0.02,0.5", "9.5,0.02,0.5"));
    assert!(named(&e, "power"), "{e}");
    // Version 3 still names its input frame.
    let e = msg(&patched(&bytes, "\"input_frame\"", "\"input_framz\""));
    assert!(
        e.contains("`input_frame`") && e.contains("version 3"),
        "{e}"
    );
}
