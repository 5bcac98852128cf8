//! Progress reporting for long stages: an indicatif bar on a terminal, nothing otherwise.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// A progress bar, or nothing. Cheap to clone and to call from worker threads.
#[derive(Clone, Default)]
pub struct Progress(Option<ProgressBar>);

impl Progress {
    /// No output.
    pub fn hidden() -> Self {
        Progress(None)
    }

    /// A bar of `len` steps with a label, drawn on stderr when it is a terminal.
    pub fn bar(len: u64, label: &str) -> Self {
        let pb = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr());
        pb.set_style(
            ProgressStyle::with_template("{prefix:>12} [{bar:40}] {pos}/{len} {msg} ({elapsed})")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        pb.set_prefix(label.to_string());
        Progress(Some(pb))
    }

    /// Sets the number of steps.
    pub fn set_len(&self, len: u64) {
        if let Some(p) = &self.0 {
            p.set_length(len);
        }
    }

    /// Advances by `n` steps.
    pub fn inc(&self, n: u64) {
        if let Some(p) = &self.0 {
            p.inc(n);
        }
    }

    /// Sets the message shown after the bar (the cost of an iteration, say).
    pub fn message(&self, msg: String) {
        if let Some(p) = &self.0 {
            p.set_message(msg);
        }
    }

    /// Removes the bar.
    pub fn finish(&self) {
        if let Some(p) = &self.0 {
            p.finish_and_clear();
        }
    }
}
