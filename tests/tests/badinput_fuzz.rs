//! The cargo-fuzz targets' properties (fuzz/fuzz_targets) on stable, in CI: seeded random and
//! mutated inputs to the scenario parser and the model loader. Neither may panic; what they
//! accept must be valid and round-trip. (`cargo +nightly fuzz run scenario|model` explores far
//! more; see docs/soak.md.)

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use reach_shared::model::Model;
use reach_shared::scenario::Scenario;

fn root() -> std::path::PathBuf {
    std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

fn check_scenario(text: &str) {
    if let Ok(s) = Scenario::parse(text) {
        s.validate().expect("a parsed scenario is valid");
        let back = Scenario::parse(&s.to_toml()).expect("to_toml output parses");
        assert_eq!(back, s, "round trip of {text:?}");
    }
}

fn check_model(bytes: &[u8]) {
    if let Ok(m) = Model::from_bytes(bytes) {
        let p = &m.params;
        assert!(!p.centers.is_empty() && p.centers.len() % 10 == 0);
        assert_eq!(p.weights.len() / 3, p.centers.len() / 10);
        assert!(p.centers.iter().chain(&p.weights).all(|x| x.is_finite()));
        assert!(p.gamma > 0.0);
        let back = Model::from_bytes(&m.to_bytes()).expect("to_bytes output loads");
        assert_eq!(back.params.weights, p.weights);
    }
}

/// One random edit of `v`: flip, overwrite, insert, delete, duplicate a range, or splice in a
/// token from `dict`.
fn mutate(rng: &mut ChaCha8Rng, v: &mut Vec<u8>, dict: &[&[u8]]) {
    let n = v.len();
    match rng.random_range(0..6) {
        0 if n > 0 => {
            let i = rng.random_range(0..n);
            v[i] ^= 1 << rng.random_range(0..8);
        }
        1 if n > 0 => {
            let i = rng.random_range(0..n);
            v[i] = rng.random();
        }
        2 => {
            let i = rng.random_range(0..=n);
            v.insert(i, rng.random());
        }
        3 if n > 0 => {
            let i = rng.random_range(0..n);
            let j = (i + rng.random_range(1..16)).min(n);
            v.drain(i..j);
        }
        4 if n > 0 => {
            let i = rng.random_range(0..n);
            let j = (i + rng.random_range(1..32)).min(n);
            let chunk = v[i..j].to_vec();
            let at = rng.random_range(0..=v.len());
            v.splice(at..at, chunk);
        }
        _ => {
            let tok = dict[rng.random_range(0..dict.len())];
            let at = rng.random_range(0..=v.len());
            v.splice(at..at, tok.iter().copied());
        }
    }
}

#[test]
fn badinput_fuzz_scenario_parser_never_panics() {
    let mut seeds: Vec<Vec<u8>> = std::fs::read_dir(root().join("scenarios"))
        .unwrap()
        .flatten()
        .map(|e| std::fs::read(e.path()).unwrap())
        .collect();
    seeds.push(
        b"start = [0.4, 0.0, -0.2]\n[[move]]\ntarget = [0.45, 0.1, -0.1]\ndamping = 450\n".to_vec(),
    );
    let dict: &[&[u8]] = &[
        b"nan",
        b"inf",
        b"-inf",
        b"1e308",
        b"-0",
        b"0x10",
        b"[[move]]\n",
        b"[move]",
        b"=",
        b"\"",
        b"'''",
        b"[",
        b"]",
        b",",
        b"\n",
        b"#",
        b"rate_hz = 1e-300\n",
        b"timeout_s = 1e400\n",
        b"switch_within_m = 2\n",
        b"payload_kg = 11\n",
        b"damping = 450\n",
        b"adapt = 1\n",
        b"target = [0.45, 0.1]\n",
        b"start = []\n",
        b"\xff",
        b"\0",
        b"{a=1}",
        b"1979-05-27",
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(0x5ce7);
    for i in 0..30_000 {
        let mut v = seeds[i % seeds.len()].clone();
        for _ in 0..rng.random_range(1..8) {
            mutate(&mut rng, &mut v, dict);
        }
        check_scenario(&String::from_utf8_lossy(&v));
    }
    // Pure noise too.
    for _ in 0..2000 {
        let n = rng.random_range(0..200);
        let v: Vec<u8> = (0..n).map(|_| rng.random_range(0x20..0x7f)).collect();
        check_scenario(&String::from_utf8_lossy(&v));
    }
}

#[test]
fn badinput_fuzz_model_loader_never_panics() {
    let good = std::fs::read(root().join("models/default.safetensors")).unwrap();
    // A small model is a better seed: mutations then hit the header and the data alike.
    let mut small = Model::from_bytes(&good).unwrap();
    small.params.centers.truncate(30);
    small.params.weights.truncate(9);
    let small = small.to_bytes();
    let n = u64::from_le_bytes(small[..8].try_into().unwrap()) as usize;
    let dict: &[&[u8]] = &[
        b"\"F32\"",
        b"\"F64\"",
        b"\"I64\"",
        b"[3]",
        b"[0,10]",
        b"[3,10]",
        b"[18446744073709551615,10]",
        b"\"data_offsets\":[0,0]",
        b"\"format_version\":\"2\"",
        b"\"format_version\":\"3\"",
        b"\"yaw_scale\":\"0.5,0.02,0.5\"",
        b"null",
        b"{}",
        b"\"__metadata__\"",
        b"\xff\xff\xff\xff\xff\xff\xff\x7f",
        b"\0\0\0\0\0\0\xf8\x7f",
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(0x30de1);
    for i in 0..20_000 {
        let mut v = small.clone();
        for _ in 0..rng.random_range(1..6) {
            // Mostly in the header (where the structure is), sometimes anywhere.
            if i % 3 != 0 && v.len() > 8 {
                let end = (8 + n).min(v.len());
                let mut h = v[8..end].to_vec();
                mutate(&mut rng, &mut h, dict);
                let mut out = v[..8].to_vec();
                out.extend_from_slice(&h);
                out.extend_from_slice(&v[end..]);
                if rng.random_bool(0.5) {
                    // Keep the length prefix consistent with the edited header.
                    out[..8].copy_from_slice(&(h.len() as u64).to_le_bytes());
                }
                v = out;
            } else {
                mutate(&mut rng, &mut v, dict);
            }
        }
        check_model(&v);
    }
    for k in 0..good.len().min(4096) {
        check_model(&good[..k]);
    }
    for _ in 0..1000 {
        let n = rng.random_range(0..300);
        let v: Vec<u8> = (0..n).map(|_| rng.random()).collect();
        check_model(&v);
    }
}
