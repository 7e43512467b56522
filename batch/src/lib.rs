//! What every batch job of `embodirsi` shares (collection, rollouts, evaluation,
//! training, annotation): the worker [`pool`] whose results come back in job order,
//! [`progress`] bars, [`plot`] support (an embedded font and a PNG writer), an evaluation's
//! [`reset_map`] (`resets.png`), and the allocator settings of [`malloc_tuning`].
#![warn(missing_docs)]

pub mod malloc_tuning;
pub mod plot;
pub mod pool;
pub mod progress;
pub mod reset_map;

pub use pool::map_in_order;
