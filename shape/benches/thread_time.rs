//! A criterion measurement of the calling thread's CPU time (CLOCK_THREAD_CPUTIME_ID via
//! the cpu-time crate): unlike wall time it does not count the slices other processes get
//! on a loaded machine.

use criterion::measurement::{Measurement, ValueFormatter, WallTime};
use std::time::Duration;

#[derive(Debug, Clone, Copy, Default)]
pub struct ThreadTime;

static WALL: WallTime = WallTime;

impl Measurement for ThreadTime {
    type Intermediate = cpu_time::ThreadTime;
    type Value = Duration;

    fn start(&self) -> Self::Intermediate {
        cpu_time::ThreadTime::now()
    }
    fn end(&self, i: Self::Intermediate) -> Self::Value {
        i.elapsed()
    }
    fn add(&self, v1: &Self::Value, v2: &Self::Value) -> Self::Value {
        *v1 + *v2
    }
    fn zero(&self) -> Self::Value {
        Duration::ZERO
    }
    fn to_f64(&self, value: &Self::Value) -> f64 {
        value.as_nanos() as f64
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        WALL.formatter()
    }
}
