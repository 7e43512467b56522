//! `embodirsi-policy`: a policy process serving the echo policy (the observed state as
//! every action) over shared memory or the openpi websocket protocol: the far end of the
//! bridge for tests and benchmarks.

use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

use clap::Parser;
use policy_bridge::openpi::OpenpiServer;
use policy_bridge::protocol::ObservationView;
use policy_bridge::shm::ShmServer;
use policy_bridge::{EchoPolicy, Policy};

/// Serve the echo policy (for tests and benchmarks of the bridge).
#[derive(Parser, Debug)]
#[command(name = "embodirsi-policy", version, about)]
struct Args {
    /// Serve over shared memory under this policy name.
    #[arg(long, conflicts_with = "ws")]
    shm: Option<String>,
    /// Serve the openpi websocket protocol on this address (e.g. 127.0.0.1:8000).
    #[arg(long)]
    ws: Option<String>,
    /// Actions per chunk.
    #[arg(long, default_value_t = 50)]
    horizon: usize,
    /// What to answer: `echo` (the observed state every step) or `sway` (a smooth motion
    /// of both arms around a pose, a function of the policy step).
    #[arg(long, default_value = "echo")]
    policy: String,
    /// Answer actions with NaN from this request on (a broken policy).
    #[arg(long)]
    nan_at: Option<u64>,
    /// A file holding the API key clients must send (`Authorization: Api-Key`), only its
    /// owner may read it (default: the EMBODIRSI_API_KEY environment variable).
    #[arg(long, value_name = "FILE")]
    api_key_file: Option<std::path::PathBuf>,
    /// Die abruptly (abort) when this request arrives: a policy process that crashes.
    #[arg(long)]
    die_at: Option<u64>,
    /// Stop answering (hang) from this request on.
    #[arg(long)]
    hang_at: Option<u64>,
    /// Append each request's policy step and prompt to this file (one line each, the
    /// step, a tab, the prompt): what a client asked for, for tests.
    #[arg(long, value_name = "FILE")]
    log_prompts: Option<std::path::PathBuf>,
}

struct Faulty {
    inner: EchoPolicy,
    sway: bool,
    count: u64,
    die_at: Option<u64>,
    hang_at: Option<u64>,
    nan_at: Option<u64>,
    prompts: Option<std::fs::File>,
}

/// Both arms swaying around a reachable Piper pose, grippers opening and closing.
fn sway(step: u64, horizon: usize) -> Vec<[f32; 14]> {
    (0..horizon as u64)
        .map(|k| {
            let t = (step + k) as f32 * 0.02;
            let s = (std::f32::consts::TAU * 0.4 * t).sin();
            let mut a = [0f32; 14];
            for base in [0, 7] {
                a[base] = 0.25 * s;
                a[base + 1] = 0.6 + 0.25 * s;
                a[base + 2] = -0.6 - 0.2 * s;
                a[base + 4] = 0.3 * s;
                a[base + 6] = 0.5 + 0.4 * s;
            }
            a
        })
        .collect()
}

impl Policy for Faulty {
    fn infer(&mut self, obs: &ObservationView<'_>) -> Result<Vec<[f32; 14]>, String> {
        self.count += 1;
        if let Some(f) = self.prompts.as_mut() {
            use std::io::Write;
            writeln!(f, "{}\t{}", obs.step, obs.prompt).map_err(|e| format!("--log-prompts: {e}"))?;
        }
        if self.die_at == Some(self.count) {
            std::process::abort();
        }
        if self.hang_at.is_some_and(|h| self.count >= h) {
            loop {
                std::thread::sleep(std::time::Duration::from_secs(1));
            }
        }
        if self.nan_at.is_some_and(|n| self.count >= n) {
            return Ok(vec![[f32::NAN; 14]; self.inner.horizon]);
        }
        if self.sway { Ok(sway(obs.step, self.inner.horizon)) } else { self.inner.infer(obs) }
    }
}

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        let _ = signal_hook::flag::register(signal, stop.clone());
    }
    if args.policy != "echo" && args.policy != "sway" {
        eprintln!("error: --policy must be echo or sway");
        return std::process::ExitCode::FAILURE;
    }
    let prompts = match &args.log_prompts {
        Some(path) => match std::fs::OpenOptions::new().create(true).append(true).open(path) {
            Ok(f) => Some(f),
            Err(e) => {
                eprintln!("error: --log-prompts {}: {e}", path.display());
                return std::process::ExitCode::FAILURE;
            }
        },
        None => None,
    };
    let mut policy = Faulty {
        inner: EchoPolicy { horizon: args.horizon },
        sway: args.policy == "sway",
        count: 0,
        die_at: args.die_at,
        hang_at: args.hang_at,
        nan_at: args.nan_at,
        prompts,
    };
    let result = match (&args.shm, &args.ws) {
        (Some(name), _) => ShmServer::create(name).and_then(|mut s| {
            println!("serving {name} over shared memory");
            s.serve(&mut policy, &stop)
        }),
        (None, Some(addr)) => policy_bridge::openpi::api_key(args.api_key_file.as_deref())
            .and_then(|key| OpenpiServer::bind(addr, key))
            .map(|s| {
                println!("serving ws://{}", s.local_addr());
                let shared: Arc<Mutex<dyn Policy>> = Arc::new(Mutex::new(policy));
                s.serve(shared, stop);
            }),
        (None, None) => Err(policy_bridge::BridgeError::transport("arguments", "give --shm NAME or --ws ADDR")),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}
