//! Injectable time: the project's one set of clocks (`shapeservo_protocol::clock`). The
//! governor itself takes `now_s` as an argument; the clocks are for drivers (reconnect
//! back-off) and for node loops.

pub use shapeservo_protocol::clock::{Clock, ManualClock, MonotonicClock};
