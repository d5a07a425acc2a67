//! Rate statistics for `shapeservo topic hz`, in the manner of `ros2 topic hz`.

use std::collections::VecDeque;
use std::time::Duration;

/// Arrival times over a sliding window, and sequence-number gaps.
#[derive(Debug, Clone)]
pub struct RateWindow {
    window: usize,
    arrivals: VecDeque<Duration>,
    last_seq: Option<u64>,
    missed: u64,
    received: u64,
}

/// What `hz` prints each second.
#[derive(Debug, Clone, PartialEq)]
pub struct RateReport {
    pub rate_hz: f64,
    pub min_gap_s: f64,
    pub max_gap_s: f64,
    pub std_dev_s: f64,
    pub window: usize,
    /// Sequence numbers skipped since the start (messages lost or dropped as stale).
    pub missed_seq: u64,
    pub received: u64,
}

impl RateWindow {
    pub fn new(window: usize) -> Self {
        Self {
            window: window.max(2),
            arrivals: VecDeque::new(),
            last_seq: None,
            missed: 0,
            received: 0,
        }
    }

    /// Records a sample that arrived at `at` (any monotonic origin) with header `seq`.
    pub fn record(&mut self, at: Duration, seq: Option<u64>) {
        self.received += 1;
        if let Some(seq) = seq {
            if let Some(last) = self.last_seq {
                if seq > last + 1 {
                    self.missed += seq - last - 1;
                }
            }
            self.last_seq = Some(seq);
        }
        self.arrivals.push_back(at);
        while self.arrivals.len() > self.window {
            self.arrivals.pop_front();
        }
    }

    /// When the last sample arrived (the origin of `record`'s times).
    pub fn last_arrival(&self) -> Option<Duration> {
        self.arrivals.back().copied()
    }

    /// Statistics of the gaps in the window, once it holds two samples.
    pub fn report(&self) -> Option<RateReport> {
        if self.arrivals.len() < 2 {
            return None;
        }
        let gaps: Vec<f64> = self
            .arrivals
            .iter()
            .zip(self.arrivals.iter().skip(1))
            .map(|(a, b)| b.saturating_sub(*a).as_secs_f64())
            .collect();
        let n = gaps.len() as f64;
        let mean = gaps.iter().sum::<f64>() / n;
        let var = gaps.iter().map(|g| (g - mean).powi(2)).sum::<f64>() / n;
        Some(RateReport {
            rate_hz: if mean > 0.0 { 1.0 / mean } else { f64::INFINITY },
            min_gap_s: gaps.iter().copied().fold(f64::INFINITY, f64::min),
            max_gap_s: gaps.iter().copied().fold(0.0, f64::max),
            std_dev_s: var.sqrt(),
            window: self.arrivals.len(),
            missed_seq: self.missed,
            received: self.received,
        })
    }
}

impl std::fmt::Display for RateReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "average rate: {:.3} Hz\n\tmin: {:.4}s max: {:.4}s std dev: {:.5}s window: {}  missed seq: {}",
            self.rate_hz, self.min_gap_s, self.max_gap_s, self.std_dev_s, self.window, self.missed_seq
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steady_ten_hertz() {
        let mut w = RateWindow::new(100);
        for i in 0..11u64 {
            w.record(Duration::from_millis(100 * i), Some(i));
        }
        let r = w.report().unwrap();
        assert!((r.rate_hz - 10.0).abs() < 1e-9, "{r:?}");
        assert!((r.min_gap_s - 0.1).abs() < 1e-12 && (r.max_gap_s - 0.1).abs() < 1e-12);
        assert_eq!(r.missed_seq, 0);
    }

    #[test]
    fn gaps_and_missed_sequence_numbers() {
        let mut w = RateWindow::new(100);
        w.record(Duration::from_millis(0), Some(1));
        w.record(Duration::from_millis(100), Some(2));
        w.record(Duration::from_millis(500), Some(6));
        let r = w.report().unwrap();
        assert_eq!(r.missed_seq, 3);
        assert!((r.max_gap_s - 0.4).abs() < 1e-12);
        assert!((r.rate_hz - 4.0).abs() < 1e-9);
    }

    #[test]
    fn window_slides() {
        let mut w = RateWindow::new(3);
        for i in 0..10u64 {
            w.record(Duration::from_millis(if i < 7 { 1000 * i } else { 7000 + 100 * (i - 6) }), None);
        }
        let r = w.report().unwrap();
        assert_eq!(r.window, 3);
        assert!((r.rate_hz - 10.0).abs() < 1e-9, "{r:?}");
        assert!(RateWindow::new(5).report().is_none());
    }
}
