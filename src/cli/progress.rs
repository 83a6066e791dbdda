//! One progress line on stderr for a command's stages: a spinner with the elapsed time for a
//! stage of unknown length, a bar with the percentage and the time left for a counted one.
//! Drawn only when stderr is a terminal, so logs, pipes and `--json` output stay clean.

use std::io::IsTerminal;
use std::time::Duration;

use indicatif::{ProgressBar, ProgressStyle};

pub struct Progress {
    bar: ProgressBar,
}

impl Default for Progress {
    fn default() -> Self {
        Self::new()
    }
}

impl Progress {
    pub fn new() -> Self {
        let bar = if std::io::stderr().is_terminal() {
            let b = ProgressBar::new_spinner();
            b.enable_steady_tick(Duration::from_millis(200));
            b
        } else {
            ProgressBar::hidden()
        };
        Progress { bar }
    }

    /// A stage whose length is not known: `msg` with a spinner and the time it has taken.
    pub fn stage(&self, msg: impl Into<String>) {
        self.restyle("{spinner} {msg} ({elapsed})", None);
        self.bar.set_message(msg.into());
    }

    /// A stage of `total` steps of `unit` (`rays`, `%`): a bar with the percentage, the
    /// count and the time left.
    pub fn counted(&self, msg: impl Into<String>, total: u64, unit: &str) {
        let template = format!(
            "{{msg}} {{bar:40}} {{percent:>3}}% {{human_pos}}/{{human_len}} {unit}, \
             {{elapsed}} so far, {{eta}} left"
        );
        self.restyle(&template, Some(total));
        self.bar.set_message(msg.into());
    }

    /// Steps done in the current counted stage (callable from worker threads).
    pub fn set(&self, done: u64) {
        self.bar.set_position(done);
    }

    fn restyle(&self, template: &str, total: Option<u64>) {
        if let Ok(style) = ProgressStyle::with_template(template) {
            self.bar.set_style(style);
        }
        self.bar.reset();
        match total {
            Some(n) => self.bar.set_length(n),
            None => self.bar.unset_length(),
        }
    }

    /// Clears the line (before the command prints its summary).
    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        // An early return with an error must not leave a half-drawn bar above the message.
        self.bar.finish_and_clear();
    }
}
