//! Bookkeeping every training loop shares: when a periodic action is due, the updates/s of the
//! window since the last log line, and sums over that window that a checkpoint keeps exactly.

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
    /// A window that already counted `count` updates (a run resumed between two log lines).
    pub fn resumed(count: u64) -> Self {
        RateWindow {
            count,
            ..Self::default()
        }
    }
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

/// serde for an `f64` a checkpoint must give back bit for bit (a loss sum since the last log
/// line): written as its IEEE bit pattern, because serde_json's default float parser may land
/// an ulp away from the value it wrote.
pub mod exact_f64 {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(x: &f64, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_u64(x.to_bits())
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        u64::deserialize(d).map(f64::from_bits)
    }
}

#[cfg(test)]
mod tests {
    #[derive(serde::Serialize, serde::Deserialize)]
    struct Sum {
        #[serde(with = "super::exact_f64")]
        x: f64,
    }

    /// Values whose shortest decimal form serde_json's default parser can miss by an ulp
    /// come back bit for bit.
    #[test]
    fn an_exact_f64_survives_json_bit_for_bit() {
        let mut x = 0.1f64;
        for i in 0..2000 {
            x = x * 1.000_123_7 + (i as f64).sin() * 1e-3;
            let text = serde_json::to_string(&Sum { x }).unwrap();
            let back: Sum = serde_json::from_str(&text).unwrap();
            assert_eq!(back.x.to_bits(), x.to_bits(), "{text}");
        }
    }
}
