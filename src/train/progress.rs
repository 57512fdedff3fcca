//! Progress output: a bar on a terminal, periodic plain lines otherwise.

use std::io::IsTerminal;
use std::time::Instant;

/// Progress output: a bar on a terminal, periodic plain lines otherwise.
pub struct Progress {
    bar: Option<indicatif::ProgressBar>,
    last_line: Instant,
    quiet: bool,
}

impl Progress {
    pub fn new(quiet: bool) -> Progress {
        Progress { bar: None, last_line: Instant::now(), quiet }
    }

    pub fn start_epoch(&mut self, label: &str, steps: u64) {
        if self.quiet {
            return;
        }
        if std::io::stderr().is_terminal() {
            let bar = indicatif::ProgressBar::new(steps);
            bar.set_style(
                indicatif::ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {msg} ETA {eta}")
                    .unwrap()
                    .progress_chars("=> "),
            );
            bar.set_prefix(label.to_string());
            self.bar = Some(bar);
        } else {
            eprintln!("{label}: {steps} steps");
        }
        self.last_line = Instant::now();
    }

    pub fn step(&mut self, done: u64, total: u64, loss: f64, pairs_per_s: f64) {
        if self.quiet {
            return;
        }
        match &self.bar {
            Some(bar) => {
                bar.set_position(done);
                bar.set_message(format!("loss {loss:.4}  {pairs_per_s:.2} pairs/s"));
            }
            None if self.last_line.elapsed().as_secs_f64() > 20.0 || done == total => {
                eprintln!("  step {done}/{total}  loss {loss:.4}  {pairs_per_s:.2} pairs/s");
                self.last_line = Instant::now();
            }
            None => {}
        }
    }

    pub fn finish_epoch(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
    }

    pub fn line(&self, s: &str) {
        if !self.quiet {
            eprintln!("{s}");
        }
    }
}
