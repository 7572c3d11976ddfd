//! How long the learner waits for data: a stretch in which the rate limiter holds updates back
//! until more env steps arrive, counted from the learner's first update (the warm-up before it is
//! the start steps, not a wait). A dead actor must not stall the learner while another one lives,
//! so `metrics.csv` logs the longest stretch of each evaluation window (`longest_data_wait_s`) and
//! `summary.json` the longest since the learner process started.

use std::time::{Duration, Instant};

#[derive(Debug, Default, Clone)]
pub struct DataWait {
    since: Option<Instant>,
    longest_in_window: Duration,
    longest: Duration,
}

impl DataWait {
    /// Notes whether, at `now`, the learner is held back for want of data.
    pub fn observe(&mut self, waiting: bool, now: Instant) {
        match (waiting, self.since) {
            (true, None) => self.since = Some(now),
            (false, Some(start)) => {
                self.since = None;
                let stretch = now.saturating_duration_since(start);
                self.longest_in_window = self.longest_in_window.max(stretch);
                self.longest = self.longest.max(stretch);
            }
            _ => {}
        }
    }

    fn open(&self, now: Instant) -> Duration {
        self.since.map_or(Duration::ZERO, |start| now.saturating_duration_since(start))
    }

    /// The longest wait since the previous call (one still open counts up to `now`), in seconds;
    /// the next window starts here.
    pub fn take_window_s(&mut self, now: Instant) -> f64 {
        let longest = self.longest_in_window.max(self.open(now));
        self.longest_in_window = Duration::ZERO;
        longest.as_secs_f64()
    }

    /// The longest wait so far, in seconds.
    pub fn longest_s(&self, now: Instant) -> f64 {
        self.longest.max(self.open(now)).as_secs_f64()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_longest_stretch_of_waiting_is_kept_per_window_and_overall() {
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        let close = |got: f64, want: f64| assert!((got - want).abs() < 1e-9, "{got} != {want}");
        let mut w = DataWait::default();
        // Waits of 300 ms (100-400) and 1200 ms (1000-2200); repeated observations change nothing.
        for (ms, waiting) in [(0, false), (100, true), (200, true), (400, false), (1000, true), (2200, false)]
        {
            w.observe(waiting, at(ms));
        }
        close(w.take_window_s(at(2300)), 1.2);
        // A new window: a 500 ms wait still open at its end counts up to then.
        w.observe(true, at(3000));
        close(w.take_window_s(at(3500)), 0.5);
        close(w.longest_s(at(3500)), 1.2);
        // Still open, it passes the longest so far.
        close(w.longest_s(at(5000)), 2.0);
        w.observe(false, at(5000));
        close(w.take_window_s(at(6000)), 2.0);
        close(w.take_window_s(at(7000)), 0.0);
    }
}
