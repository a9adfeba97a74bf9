//! Progress bars on stderr, drawn only when stderr is a terminal and only once the work has
//! taken about a second (a short run shows nothing): the seeds of a sweep, the simulated time
//! of a single run, the rows of a replay, the calibration.
//!
//! A single run reports its simulated time through [`sim_time_at`], which the run loops call
//! at each step; it costs one relaxed atomic load when no bar is active (a sweep, a test, a
//! pipe), so a run's figures and speed do not depend on it.

use std::io::IsTerminal as _;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, PoisonError};
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// How long work runs before its bar appears.
const SHOW_AFTER: Duration = Duration::from_secs(1);

/// A progress bar that draws on stderr once [`SHOW_AFTER`] has passed, if stderr is a
/// terminal; hidden otherwise. Cheap to update.
#[derive(Debug)]
pub struct Progress {
    bar: ProgressBar,
    started: Instant,
    terminal: bool,
    shown: AtomicBool,
}

impl Progress {
    /// A bar of `len` steps named `label`, counting `unit`.
    pub fn new(label: &str, len: u64, unit: &str) -> Self {
        Self::with_template(
            label,
            len,
            &format!(
                "{{prefix}} {{bar:40}} {{pos}}/{{len}} {unit}, {{elapsed}} elapsed, eta {{eta}}"
            ),
        )
    }

    /// A bar of `len` steps drawn with an indicatif `template`.
    fn with_template(label: &str, len: u64, template: &str) -> Self {
        let bar = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::hidden());
        if let Ok(style) = ProgressStyle::with_template(template) {
            bar.set_style(style);
        }
        bar.set_prefix(label.to_owned());
        Self {
            bar,
            started: Instant::now(),
            terminal: std::io::stderr().is_terminal(),
            shown: AtomicBool::new(false),
        }
    }

    /// Shows the bar once the work has taken long enough.
    fn maybe_show(&self) {
        if self.terminal
            && !self.shown.load(Ordering::Relaxed)
            && self.started.elapsed() >= SHOW_AFTER
            && !self.shown.swap(true, Ordering::Relaxed)
        {
            self.bar.set_draw_target(ProgressDrawTarget::stderr());
        }
    }

    /// `delta` more steps done.
    pub fn inc(&self, delta: u64) {
        self.bar.inc(delta);
        self.maybe_show();
    }

    /// `position` steps done.
    pub fn set_position(&self, position: u64) {
        self.bar.set_position(position);
        self.maybe_show();
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.bar.finish_and_clear();
    }
}

/// Whether a single run's simulated-time bar is active.
static SIM_TIME_ACTIVE: AtomicBool = AtomicBool::new(false);
/// That bar.
static SIM_TIME: Mutex<Option<Progress>> = Mutex::new(None);

/// Starts the simulated-time bar of a single run of `duration_secs` (tenths of a second);
/// it ends when the guard is dropped. Nothing when stderr is not a terminal.
pub fn sim_time(label: &str, duration_secs: f64) -> SimTimeGuard {
    if std::io::stderr().is_terminal() {
        let len = (duration_secs * 10.0).round().max(1.0) as u64;
        let bar = Progress::with_template(
            label,
            len,
            "{prefix} {bar:40} {msg} simulated, {elapsed} elapsed, eta {eta}",
        );
        *SIM_TIME.lock().unwrap_or_else(PoisonError::into_inner) = Some(bar);
        SIM_TIME_ACTIVE.store(true, Ordering::Relaxed);
    }
    SimTimeGuard(())
}

/// A single run's loop reports its simulated time, seconds.
pub fn sim_time_at(t_secs: f64) {
    if !SIM_TIME_ACTIVE.load(Ordering::Relaxed) {
        return;
    }
    if let Some(bar) = SIM_TIME
        .lock()
        .unwrap_or_else(PoisonError::into_inner)
        .as_ref()
    {
        let position = (t_secs * 10.0) as u64;
        if position != bar.bar.position() {
            bar.bar.set_message(format!("{t_secs:.1} s"));
            bar.set_position(position);
        }
    }
}

/// Ends the simulated-time bar when dropped.
#[derive(Debug)]
pub struct SimTimeGuard(());

impl Drop for SimTimeGuard {
    fn drop(&mut self) {
        SIM_TIME_ACTIVE.store(false, Ordering::Relaxed);
        SIM_TIME
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .take();
    }
}

/// A spinner with the elapsed time, for work whose steps are not counted here (the
/// calibration's least squares run inside worldmodel): drawn on stderr once the work has
/// taken [`SHOW_AFTER`], if stderr is a terminal, until the spinner is dropped.
#[derive(Debug)]
pub struct Spinner {
    done: Option<std::sync::mpsc::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Spinner {
    /// Starts the spinner named `label`.
    pub fn new(label: &str) -> Self {
        if !std::io::stderr().is_terminal() {
            return Self {
                done: None,
                thread: None,
            };
        }
        let (done, finished) = std::sync::mpsc::channel::<()>();
        let label = label.to_owned();
        let thread = std::thread::spawn(move || {
            if finished.recv_timeout(SHOW_AFTER).is_ok() {
                return;
            }
            let bar = ProgressBar::with_draw_target(None, ProgressDrawTarget::stderr());
            if let Ok(style) = ProgressStyle::with_template("{spinner} {prefix}, {elapsed}") {
                bar.set_style(style);
            }
            bar.set_prefix(label);
            bar.enable_steady_tick(Duration::from_millis(100));
            // Until the spinner is dropped (the sender gone or a message sent).
            let _ = finished.recv();
            bar.finish_and_clear();
        });
        Self {
            done: Some(done),
            thread: Some(thread),
        }
    }
}

impl Drop for Spinner {
    fn drop(&mut self) {
        drop(self.done.take());
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}
