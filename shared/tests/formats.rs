//! The SPEC §7 formats: strict scenario parsing, exact log round trip, model file checks.

use reach_shared::log::{self, LogRow};
use reach_shared::model::{Model, ModelError};
use reach_shared::rbf::RbfParams;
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
