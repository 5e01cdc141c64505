//! Model::from_bytes on arbitrary bytes: never panics; what it accepts is finite, has consistent
//! shapes and round-trips through to_bytes.
#![no_main]

use libfuzzer_sys::fuzz_target;
use reach_shared::model::Model;

fuzz_target!(|bytes: &[u8]| {
    if let Ok(m) = Model::from_bytes(bytes) {
        let p = &m.params;
        assert!(!p.centers.is_empty() && p.centers.len() % 10 == 0);
        assert_eq!(p.weights.len() / 3, p.centers.len() / 10);
        assert!(p.centers.iter().chain(&p.weights).all(|x| x.is_finite()));
        assert!(p.gamma > 0.0);
        let back = Model::from_bytes(&m.to_bytes()).expect("to_bytes output loads");
        assert_eq!(back.params.weights, p.weights);
    }
});
