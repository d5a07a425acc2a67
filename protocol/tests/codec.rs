//! Round trips of every message, and one test per rejection the decoder makes.

use proptest::prelude::*;
use shapeservo_protocol::*;

fn round_trip<M: Message + PartialEq + std::fmt::Debug>(msg: M) {
    let bytes = encode(&msg).expect("valid sample encodes");
    assert_eq!(peek_kind(&bytes).unwrap(), M::KIND);
    let back: M = decode(&bytes).expect("own encoding decodes");
    assert_eq!(back, msg);
    let (kind, json) = decode_to_json(&bytes).expect("json");
    assert_eq!(kind, M::KIND);
    assert!(json.get("header").is_some(), "{json}");
}

#[test]
fn every_message_round_trips() {
    round_trip(samples::observation(64, 18));
    round_trip(samples::robot_state());
    round_trip(samples::velocity_command());
    round_trip(samples::prediction(64));
    round_trip(samples::target(18));
    round_trip(samples::planner_status());
    round_trip(samples::emergency_stop());
    round_trip(samples::world_state());
    round_trip(samples::model_package());
    round_trip(samples::model_request());
    round_trip(samples::model_reply());
    round_trip(samples::active_model());
    round_trip(samples::sim_occluder());
    round_trip(shapeservo_protocol::SimOccluder { occluder: None, ..samples::sim_occluder() });
    assert_eq!(samples::all_encoded().len(), MessageKind::ALL.len());
}

#[test]
fn unusable_observation_round_trips_empty() {
    let mut obs = samples::observation(64, 18);
    obs.usable = false;
    obs.points.clear();
    obs.visible.clear();
    obs.features.clear();
    round_trip(obs);
}

#[test]
fn json_summarises_blobs() {
    let bytes = encode(&samples::model_package()).unwrap();
    let (_, json) = decode_to_json(&bytes).unwrap();
    assert_eq!(json["package"]["bytes"], 1024);
}

#[test]
fn rejects_trailing_bytes() {
    let mut bytes = encode(&samples::velocity_command()).unwrap();
    bytes.extend_from_slice(&[0, 0, 7]);
    assert_eq!(
        decode::<VelocityCommand>(&bytes),
        Err(DecodeError::TrailingBytes {
            kind: MessageKind::VelocityCommand,
            count: 3
        })
    );
}

#[test]
fn rejects_unknown_version() {
    let mut bytes = encode(&samples::velocity_command()).unwrap();
    // The version is the first varint; 1 encodes as the single byte 0x01.
    assert_eq!(bytes[0], PROTOCOL_VERSION as u8);
    bytes[0] = 9;
    assert_eq!(
        decode::<VelocityCommand>(&bytes),
        Err(DecodeError::UnknownVersion {
            found: 9,
            supported: PROTOCOL_VERSION
        })
    );
}

#[test]
fn rejects_unknown_and_wrong_kind() {
    let mut bytes = encode(&samples::velocity_command()).unwrap();
    assert_eq!(
        decode::<RobotState>(&bytes),
        Err(DecodeError::WrongKind {
            expected: MessageKind::RobotState,
            found: MessageKind::VelocityCommand
        })
    );
    bytes[1] = 200;
    assert_eq!(decode::<VelocityCommand>(&bytes), Err(DecodeError::UnknownKind(200)));
}

#[test]
fn rejects_empty_and_truncated() {
    assert_eq!(decode::<VelocityCommand>(&[]), Err(DecodeError::Truncated));
    // The version alone, then nothing.
    assert_eq!(decode::<VelocityCommand>(&[shapeservo_protocol::PROTOCOL_VERSION as u8]), Err(DecodeError::Truncated));
    let bytes = encode(&samples::observation(64, 18)).unwrap();
    for cut in [3, bytes.len() / 2, bytes.len() - 1] {
        assert!(
            matches!(
                decode::<Observation>(&bytes[..cut]),
                Err(DecodeError::Malformed { .. })
            ),
            "cut at {cut}"
        );
    }
}

/// Builds a message that `encode` would refuse by serialising it directly.
fn raw<M: serde::Serialize>(msg: &M) -> Vec<u8> {
    postcard::to_stdvec(msg).unwrap()
}

#[test]
fn rejects_points_against_visibility_mask() {
    let mut obs = samples::observation(64, 18);
    obs.visible.pop();
    assert_eq!(
        decode::<Observation>(&raw(&obs)),
        Err(DecodeError::DimensionMismatch {
            field: "visible",
            expected: 64,
            found: 63
        })
    );
    assert!(matches!(encode(&obs), Err(EncodeError::Invalid(_))));
}

#[test]
fn rejects_features_against_spec() {
    let mut obs = samples::observation(64, 18);
    obs.features.push(0.0);
    assert_eq!(
        decode::<Observation>(&raw(&obs)),
        Err(DecodeError::DimensionMismatch {
            field: "features",
            expected: 18,
            found: 19
        })
    );
    let mut target = samples::target(18);
    target.feature_spec.dim = 12;
    assert!(matches!(
        decode::<Target>(&raw(&target)),
        Err(DecodeError::DimensionMismatch { field: "features", .. })
    ));
}

#[test]
fn rejects_wrong_dimension_command() {
    let mut cmd = samples::velocity_command();
    cmd.velocity_mps.push(0.0);
    assert_eq!(
        decode::<VelocityCommand>(&raw(&cmd)),
        Err(DecodeError::DimensionMismatch {
            field: "velocity_mps",
            expected: 3,
            found: 4
        })
    );
}

#[test]
fn rejects_non_finite_floats() {
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut cmd = samples::velocity_command();
        cmd.velocity_mps[1] = bad;
        assert_eq!(
            decode::<VelocityCommand>(&raw(&cmd)),
            Err(DecodeError::NonFinite {
                field: "velocity_mps"
            })
        );
        let mut obs = samples::observation(8, 4);
        obs.points[3][2] = bad;
        assert_eq!(
            decode::<Observation>(&raw(&obs)),
            Err(DecodeError::NonFinite { field: "points" })
        );
        let mut state = samples::robot_state();
        state.position_m[0] = bad;
        assert!(matches!(
            decode::<RobotState>(&raw(&state)),
            Err(DecodeError::NonFinite { .. })
        ));
        let mut pred = samples::prediction(8);
        pred.points[0][0] = bad;
        assert!(matches!(
            decode::<Prediction>(&raw(&pred)),
            Err(DecodeError::NonFinite { .. })
        ));
    }
}

#[test]
fn rejects_sizes_over_limits() {
    let too_big = vec![0u8; limits::MAX_MESSAGE_BYTES + 1];
    assert_eq!(
        decode::<Observation>(&too_big),
        Err(DecodeError::TooLarge {
            len: limits::MAX_MESSAGE_BYTES + 1,
            max: limits::MAX_MESSAGE_BYTES
        })
    );
    let mut obs = samples::observation(8, 4);
    obs.points = vec![[0.0; 3]; limits::MAX_POINTS + 1];
    obs.visible = vec![true; limits::MAX_POINTS + 1];
    assert!(matches!(
        decode::<Observation>(&raw(&obs)),
        Err(DecodeError::TooMany { field: "points", .. })
    ));
}

#[test]
fn rejects_bad_ids_on_the_wire() {
    let mut bytes = encode(&samples::emergency_stop()).unwrap();
    // The sender id "operator" sits in the header; turn its first byte into '/'.
    let pos = bytes.windows(8).position(|w| w == b"operator").unwrap();
    bytes[pos] = b'/';
    assert!(matches!(
        decode::<EmergencyStop>(&bytes),
        Err(DecodeError::Malformed { .. })
    ));
}

#[test]
fn rejects_inconsistent_prediction_and_unusable_observation() {
    let mut pred = samples::prediction(8);
    pred.for_seq = pred.from_seq + 3;
    assert!(matches!(
        decode::<Prediction>(&raw(&pred)),
        Err(DecodeError::BadValue { field: "for_seq", .. })
    ));
    let mut obs = samples::observation(8, 4);
    obs.usable = false;
    assert!(matches!(
        decode::<Observation>(&raw(&obs)),
        Err(DecodeError::BadValue { field: "usable", .. })
    ));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        // Random bytes either decode into a message that passes its own checks and
        // survives a round trip, or are refused with an error that says why.
        match decode_to_json(&bytes) {
            Ok((_, json)) => prop_assert!(json.get("header").is_some()),
            Err(e) => prop_assert!(!e.to_string().is_empty()),
        }
        match decode::<Observation>(&bytes) {
            Ok(obs) => prop_assert_eq!(decode::<Observation>(&encode(&obs).unwrap()).unwrap(), obs),
            Err(e) => prop_assert!(!e.to_string().is_empty()),
        }
        match decode::<VelocityCommand>(&bytes) {
            Ok(cmd) => {
                prop_assert!(cmd.velocity_mps.len() == 3 && cmd.velocity_mps.iter().all(|v| v.is_finite()));
                prop_assert_eq!(decode::<VelocityCommand>(&encode(&cmd).unwrap()).unwrap(), cmd);
            }
            Err(e) => prop_assert!(!e.to_string().is_empty()),
        }
        // Every message's own bytes with random bytes appended are refused: nothing trails
        // a message.
        if !bytes.is_empty() {
            for good in samples::all_encoded() {
                let mut longer = good.clone();
                longer.extend_from_slice(&bytes);
                prop_assert!(decode_to_json(&longer).is_err(), "{} trailing bytes were accepted", bytes.len());
            }
        }
    }

    #[test]
    fn mutated_messages_never_panic(
        which in 0usize..12,
        flips in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
        cut in any::<prop::sample::Index>(),
        truncate in any::<bool>(),
    ) {
        let mut bytes = samples::all_encoded()[which].clone();
        for (idx, value) in flips {
            let i = idx.index(bytes.len());
            bytes[i] = value;
        }
        if truncate {
            bytes.truncate(cut.index(bytes.len() + 1));
        }
        // Whatever decodes must be valid: a decoded message passes its own checks.
        if let Ok((_, json)) = decode_to_json(&bytes) {
            prop_assert!(json.get("header").is_some());
        }
    }
}
