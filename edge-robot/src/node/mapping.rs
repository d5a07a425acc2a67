//! Between the library's types and the wire's: counters, events, mode, command deadlines
//! and payload faults.


use shapeservo_protocol as protocol;
use shapeservo_protocol::DecodeError;

use crate::edge::RobotStatus;
use crate::governor::{PayloadFault, SafetyCounters, SafetyEvent, VelocityCommand};


/// The wire-side mapping of the library's counters (the protocol has
/// coarser categories).
pub fn protocol_counters(counters: &SafetyCounters, clamped_ticks: u64) -> protocol::SafetyCounters {
    protocol::SafetyCounters {
        clamped: clamped_ticks,
        expired: counters.expired,
        rejected: counters.rejected(),
        watchdog: counters.watchdog_trips,
        unauthorised: counters.unauthorised,
        estops: counters.estop_engaged,
    }
}

/// Whether a library event means the safety layer cut the command.
pub(super) fn is_clamp(event: SafetyEvent) -> bool {
    matches!(
        event,
        SafetyEvent::SpeedClamped
            | SafetyEvent::WorkspaceClamped
            | SafetyEvent::AccelLimited
            | SafetyEvent::DeadlineBraking
            | SafetyEvent::LimitConflict
    )
}

/// Maps one tick's library events onto the protocol's, each at most once, in
/// a fixed order. Events with no wire counterpart (accepted, reset, clock and
/// driver faults, which show in the mode) are left out.
pub fn protocol_events(events: &[SafetyEvent], sim_wall_contact: bool) -> Vec<protocol::SafetyEvent> {
    use protocol::SafetyEvent as P;
    let has = |f: &dyn Fn(SafetyEvent) -> bool| events.iter().any(|e| f(*e));
    let mut out = Vec::new();
    let mut push = |on: bool, e: P| {
        if on {
            out.push(e);
        }
    };
    push(has(&is_clamp), P::Clamped);
    push(has(&|e| e == SafetyEvent::Expired), P::Expired);
    push(
        has(&|e| {
            matches!(
                e,
                SafetyEvent::RejectedNonFinite
                    | SafetyEvent::RejectedWrongDimension
                    | SafetyEvent::RejectedUndecodable
                    | SafetyEvent::RejectedStale
            )
        }),
        P::Rejected,
    );
    push(has(&|e| e == SafetyEvent::WatchdogTrip), P::Watchdog);
    push(has(&|e| e == SafetyEvent::Unauthorised), P::Unauthorised);
    push(has(&|e| e == SafetyEvent::EStopEngaged), P::EmergencyStop);
    push(has(&|e| e == SafetyEvent::WorkspaceClamped) || sim_wall_contact, P::WorkspaceContact);
    out
}

/// The mode a status reports: the latch first, then a driver fault, then
/// whether a command is being followed.
pub fn protocol_mode(status: &RobotStatus) -> protocol::RobotMode {
    if status.estop_engaged {
        protocol::RobotMode::EmergencyStopped
    } else if status.driver_fault.is_some() {
        protocol::RobotMode::Disconnected
    } else if status.applied_command_seq.is_some() {
        protocol::RobotMode::Running
    } else {
        protocol::RobotMode::Idle
    }
}

/// A command's deadline on the edge clock, timed from its arrival: the validity the
/// planner gave it (`valid_until_ns − stamp_ns`, both on the planner's clock) less how much
/// later than the fastest recent command it arrived (`lag_s`, from a
/// [`SenderClock`](shapeservo_protocol::clock::SenderClock)). Neither depends on the two
/// machines' clocks agreeing; a command delayed by its validity or more is expired on
/// arrival.
pub fn deadline_on_edge_clock(valid_until_ns: u64, stamp_ns: u64, lag_s: f64, now_edge_s: f64) -> f64 {
    let validity_ns = i128::from(valid_until_ns) - i128::from(stamp_ns);
    now_edge_s + validity_ns as f64 * 1e-9 - lag_s
}

/// Which counter a decode failure of a command belongs to.
pub fn payload_fault(error: &DecodeError) -> PayloadFault {
    match error {
        DecodeError::NonFinite { .. } => PayloadFault::NonFinite,
        DecodeError::DimensionMismatch { .. } => PayloadFault::WrongDimension,
        _ => PayloadFault::Undecodable,
    }
}

/// Turns a decoded wire command into the governor's input.
pub fn governor_command(command: &protocol::VelocityCommand, lag_s: f64, now_edge_s: f64) -> VelocityCommand {
    VelocityCommand {
        seq: command.header.seq,
        sender: command.header.sender.to_string(),
        velocity_mps: command.velocity_mps.clone(),
        valid_until_s: deadline_on_edge_clock(command.valid_until_ns, command.header.stamp_ns, lag_s, now_edge_s),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::governor::SafetyEvent;
    use shapeservo_protocol::DecodeError;

    fn status() -> RobotStatus {
        RobotStatus {
            seq: 3,
            time_s: 1.0,
            position_m: Some(nalgebra::Vector3::zeros()),
            velocity_mps: nalgebra::Vector3::zeros(),
            applied_command_seq: None,
            estop_engaged: false,
            driver_fault: None,
            counters: SafetyCounters::default(),
            events: Vec::new(),
        }
    }

    #[test]
    fn mode_prefers_the_latch_then_the_fault_then_the_command() {
        let mut s = status();
        assert_eq!(protocol_mode(&s), protocol::RobotMode::Idle);
        s.applied_command_seq = Some(1);
        assert_eq!(protocol_mode(&s), protocol::RobotMode::Running);
        s.driver_fault = Some("link down".into());
        assert_eq!(protocol_mode(&s), protocol::RobotMode::Disconnected);
        s.estop_engaged = true;
        assert_eq!(protocol_mode(&s), protocol::RobotMode::EmergencyStopped);
    }

    #[test]
    fn events_map_once_each_and_drop_the_unmapped_ones() {
        use protocol::SafetyEvent as P;
        let events = [
            SafetyEvent::Accepted,
            SafetyEvent::SpeedClamped,
            SafetyEvent::AccelLimited,
            SafetyEvent::RejectedNonFinite,
            SafetyEvent::RejectedUndecodable,
            SafetyEvent::WorkspaceClamped,
            SafetyEvent::EStopReset,
            SafetyEvent::DriverFault,
        ];
        assert_eq!(
            protocol_events(&events, false),
            vec![P::Clamped, P::Rejected, P::WorkspaceContact]
        );
        assert_eq!(protocol_events(&[], true), vec![P::WorkspaceContact]);
        assert_eq!(
            protocol_events(&[SafetyEvent::WatchdogTrip, SafetyEvent::Expired, SafetyEvent::Unauthorised, SafetyEvent::EStopEngaged], false),
            vec![P::Expired, P::Watchdog, P::Unauthorised, P::EmergencyStop]
        );
    }

    #[test]
    fn counters_fold_rejections_into_one_total() {
        let c = SafetyCounters {
            rejected_non_finite: 2,
            rejected_wrong_dimension: 3,
            rejected_undecodable: 4,
            expired: 5,
            watchdog_trips: 6,
            unauthorised: 7,
            estop_engaged: 8,
            ..SafetyCounters::default()
        };
        let p = protocol_counters(&c, 9);
        assert_eq!(
            p,
            protocol::SafetyCounters { clamped: 9, expired: 5, rejected: 9, watchdog: 6, unauthorised: 7, estops: 8 }
        );
    }

    #[test]
    fn deadlines_are_timed_from_arrival_less_the_extra_delay() {
        let stamp = 1_700_000_000_000_000_000u64;
        // 250 ms of validity, arriving on time, then 100 ms later than the fastest.
        assert!((deadline_on_edge_clock(stamp + 250_000_000, stamp, 0.0, 10.0) - 10.25).abs() < 1e-9);
        assert!((deadline_on_edge_clock(stamp + 250_000_000, stamp, 0.1, 10.0) - 10.15).abs() < 1e-9);
        // Delayed past its validity, or valid until before it was sent: expired on arrival.
        assert!(deadline_on_edge_clock(stamp + 250_000_000, stamp, 0.3, 10.0) < 10.0);
        assert!(deadline_on_edge_clock(stamp - 1_000_000_000, stamp, 0.0, 10.0) < 10.0);
        assert!(deadline_on_edge_clock(u64::MAX, 0, 0.0, 0.0).is_finite());
    }

    #[test]
    fn decode_failures_are_classified() {
        assert_eq!(payload_fault(&DecodeError::NonFinite { field: "velocity_mps" }), PayloadFault::NonFinite);
        assert_eq!(
            payload_fault(&DecodeError::DimensionMismatch { field: "velocity_mps", expected: 3, found: 2 }),
            PayloadFault::WrongDimension
        );
        assert_eq!(payload_fault(&DecodeError::Truncated), PayloadFault::Undecodable);
    }
}
