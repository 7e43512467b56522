#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| (fuzzing::target("urdf").expect("a target of fuzzing::TARGETS"))(data));
