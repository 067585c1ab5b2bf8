//! Progress on standard error: for a person at a terminal, never in the way of a script.
//!
//! On a terminal, `match` shows what it is doing on one line rewritten in place and `pairs`
//! draws a bar; when standard error is piped, `match` prints nothing but errors (callers
//! read its one-line error message) and `pairs` prints a line every few seconds, as it
//! always has; `--quiet` silences both.

use std::io::{IsTerminal, Write};
use std::time::Instant;

use lightglue_wgpu::GpuContext;

/// Seconds between the progress lines of a job whose standard error is not a terminal.
const LINE_SECS: f64 = 5.0;

/// Tells `gpu`'s pipeline preparation to show its count of kernels compiled (the library's
/// terminal hook, silent when piped), unless `quiet`: a cold driver takes tens of seconds.
pub fn show_compilation(gpu: &GpuContext, quiet: bool) {
    if !quiet {
        gpu.set_prepare_hook(Some(lightglue_wgpu::gpu::stderr_progress()));
    }
}

/// What a short command is doing, one step at a time on one terminal line.
pub struct Steps {
    on: bool,
}

impl Steps {
    /// Shown only on a terminal and without `quiet`.
    pub fn new(quiet: bool) -> Self {
        Self {
            on: !quiet && std::io::stderr().is_terminal(),
        }
    }

    /// Replaces the line with `what` (an ongoing step: "Extracting a.jpg").
    pub fn step(&self, what: &str) {
        if self.on {
            let mut err = std::io::stderr().lock();
            let _ = write!(err, "\r\x1b[2K{what} ...");
            let _ = err.flush();
        }
    }

    /// Clears the line, before the results are printed.
    pub fn done(&self) {
        if self.on {
            let mut err = std::io::stderr().lock();
            let _ = write!(err, "\r\x1b[2K");
            let _ = err.flush();
        }
    }
}

impl Drop for Steps {
    /// An error leaves no half-line before its message.
    fn drop(&mut self) {
        self.done();
    }
}

/// A job's progress over `total` items: a bar on a terminal, a line every few seconds
/// otherwise (pairs done, pairs/s, time left), nothing with `quiet`. Messages said through
/// it ([`Progress::say`]) are always printed, above the bar.
pub struct Progress {
    bar: Option<indicatif::ProgressBar>,
    lines: bool,
    prefix: &'static str,
    total: usize,
    start: Instant,
    last_line: Instant,
}

impl Progress {
    /// Progress over `total` pairs; `prefix` starts the plain lines.
    pub fn new(total: usize, quiet: bool, prefix: &'static str) -> Self {
        let terminal = std::io::stderr().is_terminal();
        let bar = (terminal && !quiet).then(|| {
            let b = indicatif::ProgressBar::new(total as u64);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:40} {pos}/{len} pairs, {per_sec}, ETA {eta} {msg}",
                )
                .expect("template"),
            );
            b
        });
        Self {
            bar,
            lines: !terminal && !quiet,
            prefix,
            total,
            start: Instant::now(),
            last_line: Instant::now(),
        }
    }

    /// Prints `line` (a failure, a rejected input) without breaking the bar.
    pub fn say(&self, line: &str) {
        match &self.bar {
            Some(b) => b.println(line),
            None => eprintln!("{line}"),
        }
    }

    /// `done` of the items are finished.
    pub fn set(&mut self, done: usize) {
        if let Some(b) = &self.bar {
            b.set_position(done as u64);
            return;
        }
        if !self.lines {
            return;
        }
        if self.last_line.elapsed().as_secs_f64() >= LINE_SECS || done == self.total {
            self.last_line = Instant::now();
            let t = self.start.elapsed().as_secs_f64();
            let rate = done as f64 / t.max(1e-9);
            let eta = if rate > 0.0 {
                (self.total - done) as f64 / rate
            } else {
                f64::NAN
            };
            eprintln!(
                "{}: {done}/{} pairs, {rate:.2} pairs/s, ETA {eta:.0} s",
                self.prefix, self.total
            );
        }
    }

    /// Removes the bar.
    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}
