//! Hostile-input harnesses.
//!
//! Every decoder and file reader that takes bytes from a peer or a file has one function
//! here, `fn(&[u8])`, that feeds it arbitrary input and must return, whatever the input:
//! no panic, no abort on allocation, no hang. The same functions are driven two ways:
//!
//! - by `cargo fuzz` (libFuzzer, coverage-guided; the crate in `fuzz/`, one binary per
//!   target, run with `scripts/fuzz.sh`), which grows the corpora in `fuzz/corpus/<target>`;
//! - by this crate's tests, which replay every kept corpus file on the stable toolchain in
//!   CI (seconds), so an input that once crashed a target stays fixed.
//!
//! Targets that read files write the input into a per-process scratch folder first
//! ([`scratch`]), since that is how the code under test meets them.

pub mod scratch;
pub mod targets;

/// A target: its name (the cargo-fuzz binary and corpus folder) and its body.
pub type Target = (&'static str, fn(&[u8]));

/// Every target, in the order `scripts/fuzz.sh all` runs them.
pub const TARGETS: &[Target] = &[
    ("can_feedback", targets::can::feedback),
    ("lcm_reassembly", targets::lcm::reassembly),
    ("msgpack_numpy", targets::openpi::msgpack_numpy),
    ("openpi_messages", targets::openpi::messages),
    ("scene_mesh", targets::scene::scene_mesh),
    ("urdf", targets::urdf::urdf),
    ("lerobot_dataset", targets::lerobot::dataset),
    ("mcap_recover", targets::mcap::recover),
    ("checkpoint_config", targets::checkpoint::config),
    ("run_config", targets::config::run_config),
];

/// The target called `name`.
pub fn target(name: &str) -> Option<fn(&[u8])> {
    TARGETS.iter().find(|(n, _)| *n == name).map(|(_, f)| *f)
}
