#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| (fuzzing::target("msgpack_numpy").expect("a target of fuzzing::TARGETS"))(data));
