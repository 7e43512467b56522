#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| (fuzzing::target("scene_mesh").expect("a target of fuzzing::TARGETS"))(data));
