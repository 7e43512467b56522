//! Progress bars for long work, on stderr (indicatif hides them when stderr is not a
//! terminal, so logs and pipes stay clean).

use indicatif::{ProgressBar, ProgressStyle};

/// A bar over `len` items counted in `unit` ("episodes", "ticks"), prefixed by `what`
/// (may be empty), with the elapsed time and an estimate of what is left.
pub fn bar(len: u64, what: &str, unit: &str) -> ProgressBar {
    let template = format!("{{prefix}} {{bar:40}} {{pos}}/{{len}} {unit} {{msg}} [{{elapsed_precise}}, eta {{eta}}]");
    let bar = ProgressBar::new(len);
    bar.set_style(ProgressStyle::with_template(&template).unwrap_or_else(|_| ProgressStyle::default_bar()));
    bar.set_prefix(what.to_string());
    bar
}

/// A spinner for work of unknown length, with the elapsed time and a message; it
/// ticks by itself (5 Hz).
pub fn spinner() -> ProgressBar {
    let bar = ProgressBar::new_spinner();
    bar.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_spinner()),
    );
    bar.enable_steady_tick(std::time::Duration::from_millis(200));
    bar
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bar_counts_its_unit_and_keeps_its_prefix() {
        let b = bar(10, "epoch 1", "samples");
        b.inc(3);
        assert_eq!((b.position(), b.length(), b.prefix()), (3, Some(10), "epoch 1".to_string()));
    }
}
