#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| (fuzzing::target("mcap_recover").expect("a target of fuzzing::TARGETS"))(data));
