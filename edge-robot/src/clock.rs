//! Injectable time. The governor itself takes `now_s` as an argument; the
//! clocks here are for drivers (reconnect back-off) and for node loops.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// A monotonic clock in seconds since an arbitrary origin.
pub trait Clock: Send {
    /// Current time in seconds. Never decreases.
    fn now_s(&self) -> f64;
}

/// Wall-time monotonic clock backed by [`std::time::Instant`].
#[derive(Debug, Clone)]
pub struct MonotonicClock {
    origin: Instant,
}

impl MonotonicClock {
    /// A clock whose zero is now.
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
    fn now_s(&self) -> f64 {
        self.origin.elapsed().as_secs_f64()
    }
}

/// A clock that only moves when told to; clones share the same time, so a
/// test can keep one handle and give another to a driver.
#[derive(Debug, Clone, Default)]
pub struct ManualClock {
    bits: Arc<AtomicU64>,
}

impl ManualClock {
    /// A clock at `t0_s`.
    pub fn new(t0_s: f64) -> Self {
        Self { bits: Arc::new(AtomicU64::new(t0_s.to_bits())) }
    }

    /// Sets the time. Going backwards is allowed here so that tests can
    /// exercise the governor's clock-fault handling.
    pub fn set(&self, t_s: f64) {
        self.bits.store(t_s.to_bits(), Ordering::SeqCst);
    }

    /// Moves the time forward by `dt_s`.
    pub fn advance(&self, dt_s: f64) {
        self.set(self.now_s() + dt_s);
    }
}

impl Clock for ManualClock {
    fn now_s(&self) -> f64 {
        f64::from_bits(self.bits.load(Ordering::SeqCst))
    }
}
