//! The twin's benchmarks behind `embodirsi bench sim|render`: each returns its figures
//! (serializable, printed as one JSON line by the command) and a readable table.

pub mod physics;
pub mod render;

/// A benchmark's result: its figures, or what stopped it.
pub type BenchResult<T> = Result<T, Box<dyn std::error::Error + Send + Sync>>;
