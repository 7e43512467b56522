#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| (fuzzing::target("openpi_messages").expect("a target of fuzzing::TARGETS"))(data));
