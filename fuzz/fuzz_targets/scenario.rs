//! Scenario::parse on arbitrary UTF-8: never panics; what it accepts is valid and round-trips.
#![no_main]

use libfuzzer_sys::fuzz_target;
use reach_shared::scenario::Scenario;

fuzz_target!(|text: &str| {
    if let Ok(s) = Scenario::parse(text) {
        s.validate().expect("a parsed scenario is valid");
        let back = Scenario::parse(&s.to_toml()).expect("to_toml output parses");
        assert_eq!(back, s);
    }
});
