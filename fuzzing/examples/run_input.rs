//! Runs one input through one target and says how long it took:
//! `cargo run -p fuzzing --example run_input -- TARGET FILE` (a slow or crashing input
//! from `fuzz/artifacts/`, on the stable build).

fn main() -> std::process::ExitCode {
    let args: Vec<String> = std::env::args().collect();
    let [_, target, file] = args.as_slice() else {
        eprintln!(
            "usage: run_input TARGET FILE (targets: {:?})",
            fuzzing::TARGETS.iter().map(|t| t.0).collect::<Vec<_>>()
        );
        return std::process::ExitCode::FAILURE;
    };
    let Some(body) = fuzzing::target(target) else {
        eprintln!("unknown target {target}");
        return std::process::ExitCode::FAILURE;
    };
    let data = match std::fs::read(file) {
        Ok(d) => d,
        Err(e) => {
            eprintln!("{file}: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    let t0 = std::time::Instant::now();
    body(&data);
    println!("{target}: {} bytes in {:.3} s", data.len(), t0.elapsed().as_secs_f64());
    std::process::ExitCode::SUCCESS
}
