//! A progress line on stderr for long `generate` and `render` runs (hand-written, no dependency):
//! frames done / total, rate and time left, redrawn in place at most [`REDRAW`] apart.
//!
//! It is drawn only when stderr is a terminal ([`std::io::IsTerminal`]) and the job is long: more than
//! [`LONG_FRAMES`] frames, or more than [`LONG_SECONDS`] expected from the rate so far. Nothing is
//! drawn in the first [`GRACE`] (a short job stays silent); the line is erased when the job ends, so
//! the one-line summary that follows stands alone. Piped or redirected stderr (scripts, tests) never
//! sees it.

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

/// A job of more frames than this counts as long.
pub const LONG_FRAMES: u64 = 10_000;
/// A job expected to take longer than this (seconds) counts as long.
pub const LONG_SECONDS: f64 = 2.0;
/// Least time between two redraws (at most 10 a second).
pub const REDRAW: Duration = Duration::from_millis(100);
/// Nothing is drawn before this much time has passed.
pub const GRACE: Duration = Duration::from_millis(500);
/// The clock is read once per this many frames (a frame can take a microsecond).
const STRIDE: u64 = 16;

/// Counts the frames of one job and draws its progress line (see the module docs).
#[derive(Debug)]
pub struct Progress {
    label: &'static str,
    total: u64,
    done: u64,
    unchecked: u64,
    start: Instant,
    last: Option<Instant>,
    terminal: bool,
    drawn: bool,
}

impl Progress {
    /// A job of `total` frames named `label` (`generate`, `render`), drawn on stderr when that is a
    /// terminal.
    pub fn on_stderr(label: &'static str, total: u64) -> Progress {
        Progress::new(label, total, std::io::stderr().is_terminal())
    }

    /// As [`Progress::on_stderr`], drawn only when `terminal`.
    pub fn new(label: &'static str, total: u64, terminal: bool) -> Progress {
        Progress {
            label,
            total,
            done: 0,
            unchecked: 0,
            start: Instant::now(),
            last: None,
            terminal,
            drawn: false,
        }
    }

    /// Frames done so far.
    pub fn done(&self) -> u64 {
        self.done
    }

    /// `n` more frames are done; redraws the line when it is due.
    pub fn add(&mut self, n: u64) {
        self.done = self.done.saturating_add(n).min(self.total);
        if !self.terminal {
            return;
        }
        self.unchecked += n;
        if self.unchecked < STRIDE && self.done < self.total {
            return;
        }
        self.unchecked = 0;
        let now = Instant::now();
        if self.last.is_some_and(|t| now - t < REDRAW) {
            return;
        }
        let elapsed = now - self.start;
        if !self.drawn && (elapsed < GRACE || !self.is_long(elapsed.as_secs_f64())) {
            return;
        }
        self.last = Some(now);
        self.drawn = true;
        let line = line(self.label, self.done, self.total, elapsed.as_secs_f64());
        let mut err = std::io::stderr().lock();
        let _ = write!(err, "\r{line}\x1b[K");
        let _ = err.flush();
    }

    /// Whether the job counts as long after `elapsed` seconds.
    fn is_long(&self, elapsed: f64) -> bool {
        self.total > LONG_FRAMES
            || (self.done > 0 && elapsed * self.total as f64 / self.done as f64 > LONG_SECONDS)
    }

    /// Erases the line (if one was drawn); also done on drop.
    pub fn finish(&mut self) {
        if self.drawn {
            let mut err = std::io::stderr().lock();
            let _ = write!(err, "\r\x1b[K");
            let _ = err.flush();
            self.drawn = false;
        }
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.finish();
    }
}

/// The progress line: `generate: 120,000 / 1,000,000 frames (12%), 41,300 frames/s, 0:21 left`.
pub fn line(label: &str, done: u64, total: u64, elapsed: f64) -> String {
    let pct = done.saturating_mul(100).checked_div(total).unwrap_or(100);
    let mut s = format!(
        "{label}: {} / {} frames ({pct}%)",
        grouped(done),
        grouped(total)
    );
    if elapsed > 0.0 && done > 0 {
        let rate = done as f64 / elapsed;
        s.push_str(&format!(", {} frames/s", grouped(rate.round() as u64)));
        let left = total.saturating_sub(done) as f64 / rate;
        s.push_str(&format!(", {} left", clock(left)));
    }
    s
}

/// `1234567` as `1,234,567`.
pub(crate) fn grouped(n: u64) -> String {
    let digits = n.to_string();
    let mut out = String::with_capacity(digits.len() + digits.len() / 3);
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

/// Seconds as `m:ss`, or `h:mm:ss` from an hour on.
fn clock(secs: f64) -> String {
    let s = if secs.is_finite() {
        secs.round().max(0.0) as u64
    } else {
        0
    };
    if s >= 3600 {
        format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
    } else {
        format!("{}:{:02}", s / 60, s % 60)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_line_reads_done_total_rate_and_time_left() {
        assert_eq!(
            line("generate", 120_000, 1_000_000, 3.0),
            "generate: 120,000 / 1,000,000 frames (12%), 40,000 frames/s, 0:22 left"
        );
        assert_eq!(line("render", 0, 50, 0.0), "render: 0 / 50 frames (0%)");
        assert_eq!(
            line("render", 1, 10_000, 1.0),
            "render: 1 / 10,000 frames (0%), 1 frames/s, 2:46:39 left"
        );
        assert_eq!(grouped(999), "999");
        assert_eq!(grouped(1000), "1,000");
        assert_eq!(clock(f64::NAN), "0:00");
    }

    #[test]
    fn counting_without_a_terminal_draws_nothing_and_caps_at_the_total() {
        let mut p = Progress::new("generate", 100, false);
        p.add(60);
        p.add(60);
        assert_eq!(p.done(), 100);
        assert!(!p.drawn);
        // a terminal, but a short job within the grace time: nothing either
        let mut p = Progress::new("generate", 100, true);
        p.add(100);
        assert!(!p.drawn);
    }
}
