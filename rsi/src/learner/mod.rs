//! The learner (issue "Learning"): the built-in CPU policy (a keypoint CNN with an
//! action-chunk head, in candle), its training (random-shift augmentation and a cosine
//! learning-rate schedule: `augment`) and checkpoints, and the advantage
//! annotation of eq. td_advantage from the task-conditioned value model (`annotate`).

pub mod advantage;
pub mod annotate;
pub mod augment;
pub mod checkpoint;
pub mod export;
pub mod layer_ops;
pub mod model;
pub mod network;
pub mod optim;
pub mod plot;
pub mod samples;
pub mod train;

/// A progress bar for long learner work (hidden when stderr is not a terminal).
pub(crate) fn progress(len: u64, what: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{prefix} {bar:40} {pos}/{len} {msg} [{elapsed_precise}, eta {eta}]")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_prefix(what.to_string());
    bar
}
