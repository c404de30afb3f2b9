//! Bookkeeping every training loop shares: when a periodic action is due, and the updates/s of
//! the window since the last log line.

use std::time::Instant;

/// `step` is a multiple of `every` (a periodic log, evaluation or checkpoint), or the last step.
pub fn due(step: u64, every: u64, last: u64) -> bool {
    (every > 0 && step.is_multiple_of(every)) || step == last
}

/// Updates counted since the last log line, and how fast they went.
pub struct RateWindow {
    start: Instant,
    count: u64,
}

impl Default for RateWindow {
    fn default() -> Self {
        RateWindow {
            start: Instant::now(),
            count: 0,
        }
    }
}

impl RateWindow {
    pub fn tick(&mut self) {
        self.count += 1;
    }
    /// Updates in the window.
    pub fn count(&self) -> u64 {
        self.count
    }
    /// Updates per second over the window, which then starts again.
    pub fn take_rate(&mut self) -> f64 {
        let rate = self.count as f64 / self.start.elapsed().as_secs_f64().max(1e-9);
        *self = Self::default();
        rate
    }
}
