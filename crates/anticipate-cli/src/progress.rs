//! Progress on stderr: a redrawn line on a terminal, a line every few seconds otherwise (logs).

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

pub struct Progress {
    label: String,
    tty: bool,
    last: Option<Instant>,
    started: Instant,
}

impl Progress {
    pub fn new(label: &str) -> Self {
        Self { label: label.into(), tty: std::io::stderr().is_terminal(), last: None, started: Instant::now() }
    }

    fn due(&mut self, final_: bool) -> bool {
        let every = if self.tty { Duration::from_millis(100) } else { Duration::from_secs(10) };
        let due = final_ || self.last.is_none_or(|t| t.elapsed() >= every);
        if due {
            self.last = Some(Instant::now());
        }
        due
    }

    pub fn update(&mut self, done: usize, total: usize) {
        if self.due(done == total) {
            let pct = if total == 0 { 100.0 } else { 100.0 * done as f64 / total as f64 };
            self.message(&format!("{done}/{total} ({pct:.0} %)"));
        }
    }

    pub fn message(&mut self, text: &str) {
        let elapsed = self.started.elapsed().as_secs_f64();
        let mut e = std::io::stderr();
        if self.tty {
            let _ = write!(e, "\r\x1b[2K{} {text} [{elapsed:.0} s]", self.label);
            let _ = e.flush();
        } else if !text.is_empty() {
            let _ = writeln!(e, "{} {text} [{elapsed:.0} s]", self.label);
        }
    }

    pub fn finish(&mut self) {
        if self.tty {
            let _ = writeln!(std::io::stderr());
        }
    }
}
