#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| (fuzzing::target("can_feedback").expect("a target of fuzzing::TARGETS"))(data));
