//! Time for the control loops, in one unit: every clock reads a [`Duration`] since its own
//! fixed origin. The planner's control core, the robot edge's loop and its drivers take a
//! [`Clock`], so that tests and the in-process cell drive them with a [`ManualClock`].

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// A time source that never runs backwards (a [`ManualClock`] may be set back by a test).
pub trait Clock: Send + std::fmt::Debug {
    /// Time since the clock's origin.
    fn now(&self) -> Duration;

    /// [`now`](Self::now) in seconds.
    fn now_s(&self) -> f64 {
        self.now().as_secs_f64()
    }
}

/// Wall-clock monotonic time since construction.
#[derive(Debug, Clone, Copy)]
pub struct MonotonicClock {
    origin: Instant,
}

impl MonotonicClock {
    /// Starts at zero now.
    pub fn new() -> Self {
        Self { origin: Instant::now() }
    }
}

impl Default for MonotonicClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for MonotonicClock {
    fn now(&self) -> Duration {
        self.origin.elapsed()
    }
}

/// Time since the Unix epoch that cannot run backwards: it reads the system clock once, at
/// construction, and then advances with [`Instant`]. Stamps that travel between machines
/// (capture stamps, command deadlines) are in this time base.
#[derive(Debug, Clone, Copy)]
pub struct EpochClock {
    origin: Instant,
    origin_since_epoch: Duration,
}

impl EpochClock {
    /// Synchronises with the system clock now.
    pub fn new() -> Self {
        Self { origin: Instant::now(), origin_since_epoch: Duration::from_nanos(crate::now_ns()) }
    }
}

impl Default for EpochClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for EpochClock {
    fn now(&self) -> Duration {
        self.origin_since_epoch + self.origin.elapsed()
    }
}

/// A clock that moves only when told to. Clones share one time, so a test keeps one handle
/// and gives another to the code under test.
#[derive(Debug, Clone, Default)]
pub struct ManualClock {
    nanos: Arc<AtomicU64>,
}

impl ManualClock {
    /// Starts at zero.
    pub fn new() -> Self {
        Self::default()
    }

    /// Moves time forward.
    pub fn advance(&self, by: Duration) {
        let add = u64::try_from(by.as_nanos()).unwrap_or(u64::MAX);
        self.nanos.fetch_add(add, Ordering::SeqCst);
    }

    /// Sets the time; going backwards is allowed, so that tests can exercise a consumer's
    /// handling of a clock fault.
    pub fn set(&self, to: Duration) {
        self.nanos.store(u64::try_from(to.as_nanos()).unwrap_or(u64::MAX), Ordering::SeqCst);
    }
}

impl Clock for ManualClock {
    fn now(&self) -> Duration {
        Duration::from_nanos(self.nanos.load(Ordering::SeqCst))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_manual_clock_moves_only_when_told_and_its_clones_share_it() {
        let clock = ManualClock::new();
        let other = clock.clone();
        assert_eq!(clock.now(), Duration::ZERO);
        clock.advance(Duration::from_millis(1500));
        assert_eq!(other.now_s(), 1.5);
        other.set(Duration::from_millis(200));
        assert_eq!(clock.now(), Duration::from_millis(200));
    }

    #[test]
    fn the_epoch_clock_starts_at_the_system_time_and_never_runs_backwards() {
        let before = crate::now_ns();
        let clock = EpochClock::new();
        let a = clock.now();
        let b = clock.now();
        assert!(b >= a);
        assert!(a.as_nanos() as u64 >= before);
    }
}
