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

/// How late each message of one sender arrives, from the sender's stamps and the
/// receiver's clock alone, whatever the two clocks' offset.
///
/// `arrival − stamp` is the offset between the two clocks plus the message's transit
/// time. Its minimum over the last [`window`](Self::new) messages is the offset plus the
/// shortest transit seen, so a message's excess over that minimum is its extra delay: how
/// much later it arrived than the fastest recent one. Decisions taken on that excess (a
/// command's remaining validity, an observation's age) do not depend on two machines'
/// clocks agreeing; [`offset_ns`](Self::offset_ns) reports the offset (plus the shortest
/// transit) for people.
///
/// A sender whose clock steps back makes its messages look late until the step leaves the
/// window (late messages are refused: the safe side); a step forward is taken at once.
#[derive(Debug, Clone)]
pub struct SenderClock {
    window: std::collections::VecDeque<i128>,
    capacity: usize,
}

impl SenderClock {
    /// Messages remembered: 256, about 25 s at the paper's 10 Hz.
    pub const DEFAULT_WINDOW: usize = 256;

    /// A tracker over the last `window` messages (at least one).
    pub fn new(window: usize) -> Self {
        let capacity = window.max(1);
        Self { window: std::collections::VecDeque::with_capacity(capacity), capacity }
    }

    /// Records a message stamped `sent_ns` by its sender and received at `received_ns` on
    /// the receiver's clock, and returns how much later it arrived than the fastest
    /// message in the window (zero for the fastest).
    pub fn observe(&mut self, sent_ns: u64, received_ns: u64) -> Duration {
        let transit = i128::from(received_ns) - i128::from(sent_ns);
        if self.window.len() == self.capacity {
            self.window.pop_front();
        }
        self.window.push_back(transit);
        let fastest = self.window.iter().copied().min().unwrap_or(transit);
        Duration::from_nanos(u64::try_from(transit - fastest).unwrap_or(u64::MAX))
    }

    /// The receiver's clock minus the sender's, plus the shortest transit in the window
    /// (ns); `None` before the first message.
    pub fn offset_ns(&self) -> Option<i128> {
        self.window.iter().copied().min()
    }
}

impl Default for SenderClock {
    fn default() -> Self {
        Self::new(Self::DEFAULT_WINDOW)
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

    #[test]
    fn the_delay_beyond_the_fastest_message_is_the_same_whatever_the_clocks_offset() {
        // The same transits (ms) seen through clocks that differ by +40 s, 0 and −3 s.
        let transits_ms = [5u64, 2, 9, 2, 150, 3];
        let mut lags = Vec::new();
        for offset_ns in [40_000_000_000i128, 0, -3_000_000_000] {
            let mut clock = SenderClock::new(16);
            let lag: Vec<Duration> = transits_ms
                .iter()
                .enumerate()
                .map(|(i, t)| {
                    let sent = 100_000_000_000 + i as u64 * 100_000_000;
                    let received = (i128::from(sent) + i128::from(*t) * 1_000_000 + offset_ns) as u64;
                    clock.observe(sent, received)
                })
                .collect();
            assert_eq!(clock.offset_ns(), Some(offset_ns + 2_000_000));
            lags.push(lag);
        }
        assert!(lags.windows(2).all(|w| w[0] == w[1]), "{lags:?}");
        // The message that took 150 ms is 148 ms later than the fastest before it.
        assert_eq!(lags[0][4], Duration::from_millis(148));
        assert_eq!(lags[0][1], Duration::ZERO);
    }

    #[test]
    fn a_slow_message_leaves_the_window_and_stops_counting() {
        let mut clock = SenderClock::new(2);
        clock.observe(0, 1_000);
        clock.observe(10, 1_010);
        // 5 000 against the 1 000 still in a window of two; one message later the window
        // holds slow ones only, and the fast one counts no more.
        assert_eq!(clock.observe(20, 5_020), Duration::from_nanos(4_000));
        assert_eq!(clock.observe(30, 5_030), Duration::ZERO);
    }
}
