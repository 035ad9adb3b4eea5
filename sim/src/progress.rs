//! The progress bar of episode jobs: episodes done, episodes/s and the live
//! success rate (drawn only on a terminal).

use indicatif::{ProgressBar, ProgressStyle};
use std::cell::Cell;

/// A bar over `total` episodes.
pub struct EpisodeBar {
    bar: ProgressBar,
    done: Cell<usize>,
    wins: Cell<usize>,
    label: &'static str,
}

impl EpisodeBar {
    /// A bar over `total` episodes, hidden unless `show`; `label` names a success.
    pub fn new(total: usize, show: bool, label: &'static str) -> Self {
        let bar = if show {
            let b = ProgressBar::new(total as u64);
            b.set_style(
                ProgressStyle::with_template(
                    "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} episodes ({per_sec}) {msg}",
                )
                .expect("valid progress template"),
            );
            b
        } else {
            ProgressBar::hidden()
        };
        EpisodeBar {
            bar,
            done: Cell::new(0),
            wins: Cell::new(0),
            label,
        }
    }

    /// Counts one finished episode.
    pub fn finished(&self, success: bool) {
        self.done.set(self.done.get() + 1);
        self.wins.set(self.wins.get() + usize::from(success));
        let (d, w) = (self.done.get(), self.wins.get());
        self.bar.set_message(format!(
            "{} {w}/{d} ({:.0}%)",
            self.label,
            100.0 * w as f64 / d as f64
        ));
        self.bar.inc(1);
    }

    /// Clears the bar.
    pub fn done(&self) {
        self.bar.finish_and_clear();
    }
}

/// The progress bar of GRPO updates: updates done, updates/s, the live mean reward.
pub struct UpdateBar {
    bar: ProgressBar,
}

impl UpdateBar {
    /// A bar over `total` updates of which `done` are already done.
    pub fn new(total: usize, done: usize, show: bool) -> Self {
        let bar = if show {
            let b = ProgressBar::new(total as u64);
            b.set_style(
                ProgressStyle::with_template(
                    "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} updates ({per_sec}) {msg}",
                )
                .expect("valid progress template"),
            );
            b.set_position(done as u64);
            b
        } else {
            ProgressBar::hidden()
        };
        UpdateBar { bar }
    }

    /// Counts one update with its mean reward.
    pub fn update(&self, mean_reward: f64) {
        self.bar
            .set_message(format!("mean reward {mean_reward:.3}"));
        self.bar.inc(1);
    }

    /// Clears the bar.
    pub fn done(&self) {
        self.bar.finish_and_clear();
    }
}
