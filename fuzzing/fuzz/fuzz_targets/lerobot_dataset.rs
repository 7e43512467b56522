#![no_main]
// The code under test turns panics inside its dependencies (the parquet and mcap crates
// panic on some corrupt input) into errors with catch_unwind, as in production. libFuzzer's
// hook would abort at the panic, before that; a panic that escapes the target still
// aborts (libfuzzer-sys catches it and aborts).
libfuzzer_sys::fuzz_target!(
    init: std::panic::set_hook(Box::new(|_| {})),
    |data: &[u8]| (fuzzing::target("lerobot_dataset").expect("a target of fuzzing::TARGETS"))(data)
);
