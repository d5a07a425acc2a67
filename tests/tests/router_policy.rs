//! Every put and liveliness token each role may send, through each router config the repo
//! ships (`router-acl.json5` with logins, `router-tls.json5` with certificates): every
//! role tries every guarded key, and a second session watches what the router lets
//! through. Only the planner's commands pass, only the operator's e-stops, targets and
//! model pushes, and each node role's liveliness tokens only under its own name.
//!
//! Ordering, not time, tells "refused" from "not yet arrived": after its attempts a role
//! sends a marker on the same link and lane, which the router forwards in order, so once
//! the watcher has the marker it has whatever the router let through before it.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeSet;
use std::time::Duration;

use shapeservo_protocol::keys::{self, Role};
use shapeservo_protocol::{CameraId, NodeId, PredictorId, RobotId};
use shapeservo_tests::routers::{Authentication, ROLES, ShippedRouter};
use shapeservo_tests::within;
use tokio::sync::mpsc;
use zenoh::key_expr::OwnedKeyExpr;
use zenoh::sample::SampleKind;

/// Every key a role publishes on, with the one role the shipped policy lets put on it.
fn guarded_keys(cell: &shapeservo_protocol::CellId) -> Vec<(OwnedKeyExpr, &'static str)> {
    let robot = RobotId::new("arm").unwrap();
    let predictor = PredictorId::new("spn").unwrap();
    vec![
        (keys::observation(cell, &CameraId::new("d455").unwrap()).unwrap(), "camera"),
        (keys::robot_state(cell, &robot).unwrap(), "robot"),
        (keys::world(cell).unwrap(), "robot"),
        (keys::command(cell).unwrap(), "planner"),
        (keys::planner_status(cell).unwrap(), "planner"),
        (keys::prediction(cell).unwrap(), "predictor"),
        (keys::model_active(&predictor).unwrap(), "predictor"),
        (keys::target(cell).unwrap(), "operator"),
        (keys::estop(cell, &robot).unwrap(), "operator"),
        (keys::sim_occluder(cell).unwrap(), "operator"),
        (keys::model_package(&predictor).unwrap(), "operator"),
    ]
}

/// The liveliness roles, and which login may declare tokens under each (tools none).
const ALIVE: [(Role, Option<&str>); 5] = [
    (Role::Camera, Some("camera")),
    (Role::Robot, Some("robot")),
    (Role::Planner, Some("planner")),
    (Role::Predictor, Some("predictor")),
    (Role::Tool, None),
];

/// A key only the test uses: a subscription on it is a role's marker on the control lane.
fn marker_key(cell: &shapeservo_protocol::CellId, role: &str) -> OwnedKeyExpr {
    OwnedKeyExpr::try_from(format!("shapeservo/{cell}/marker/{role}")).unwrap()
}

async fn forgeries_never_pass(authentication: Authentication, name: &str) {
    let router = ShippedRouter::start(authentication, name).await;
    let cell = router.cell.clone();
    let guarded = guarded_keys(&cell);
    // The watcher is a viewer: it may listen to everything and put nothing.
    let watcher = router.session("viewer").await;
    let (tx, mut rx) = mpsc::unbounded_channel::<(String, String)>();
    let mut subscribers = Vec::new();
    for pattern in [keys::everything().unwrap(), keys::sim_all().unwrap()] {
        let tx = tx.clone();
        let subscriber = watcher
            .declare_subscriber(pattern)
            .callback(move |s| {
                let _ = tx.send((s.key_expr().as_str().to_owned(), String::from_utf8_lossy(&s.payload().to_bytes()).into_owned()));
            })
            .await
            .unwrap();
        subscribers.push(subscriber);
    }
    let (alive_tx, mut alive_rx) = mpsc::unbounded_channel::<String>();
    let _tokens = watcher
        .liveliness()
        .declare_subscriber(keys::alive_all(&cell).unwrap())
        .callback(move |s| {
            if s.kind() == SampleKind::Put {
                let _ = alive_tx.send(s.key_expr().as_str().to_owned());
            }
        })
        .await
        .unwrap();

    let mut passed: BTreeSet<(String, String)> = BTreeSet::new();
    let mut tokens: BTreeSet<String> = BTreeSet::new();
    for role in ROLES {
        let session = router.session(role).await;
        // The role's own first allowed key carries its data-lane marker; the viewer has none.
        let own = guarded.iter().find(|(_, allowed)| *allowed == role).map(|(key, _)| key.clone());
        let put = async |key: &OwnedKeyExpr, payload: String| {
            within("put", session.put(key, payload).congestion_control(zenoh::qos::CongestionControl::Block)).await.unwrap();
        };
        // The role's allowed keys first: after the TLS router had refused a put, the
        // session's next puts were now and then lost as well (in about one run in five,
        // allowed ones included), so the refused ones go last and the marker below is
        // put until one arrives.
        let forge_puts = async || {
            let (allowed, refused): (Vec<_>, Vec<_>) = guarded.iter().partition(|(_, allowed)| *allowed == role);
            for (key, _) in allowed.into_iter().chain(refused) {
                put(key, format!("from {role}")).await;
            }
        };
        // Liveliness tokens under every role's name, then the control-lane marker: a
        // subscription the watcher sees match, which the router forwards after them.
        let declare_tokens_and_marker = async || {
            let liveliness = session.liveliness();
            let mut held = Vec::new();
            for (alive_role, _) in ALIVE {
                let key = keys::alive(&cell, alive_role, &NodeId::new(format!("forged-by-{role}")).unwrap()).unwrap();
                held.push(within("declare a token", liveliness.declare_token(key)).await.unwrap());
            }
            let subscription = within("marker subscription", session.declare_subscriber(marker_key(&cell, role))).await.unwrap();
            let matched = shapeservo_tests::matched_publisher(&watcher, marker_key(&cell, role)).await;
            (held, subscription, matched)
        };
        let declared = match &own {
            Some(own) => {
                let declared = declare_tokens_and_marker().await;
                // Then data: put until the watcher has one, so that the path through the
                // router is known to be up, then every key, then the data-lane marker.
                let mut pace = tokio::time::interval(Duration::from_millis(20));
                let mut round = 0;
                loop {
                    pace.tick().await;
                    round += 1;
                    put(own, format!("{role}-ready-{round}")).await;
                    if let Ok(Some((_, payload))) = tokio::time::timeout(Duration::from_millis(1), rx.recv()).await
                        && payload.starts_with(&format!("{role}-ready-"))
                    {
                        break;
                    }
                }
                forge_puts().await;
                // The marker, until one arrives: every copy follows all the attempts.
                let marker = format!("{role}-done");
                let mut copies = 0;
                within(&format!("the marker {marker}"), async {
                    loop {
                        copies += 1;
                        put(own, marker.clone()).await;
                        let next_copy = tokio::time::Instant::now() + Duration::from_millis(100);
                        while let Ok(Some((key, payload))) = tokio::time::timeout_at(next_copy, rx.recv()).await {
                            if payload == marker {
                                return;
                            }
                            passed.insert((key, payload));
                        }
                    }
                })
                .await;
                if copies > 1 {
                    println!("{authentication:?}: {role}'s marker arrived after {copies} copies");
                }
                declared
            }
            // The viewer may put nothing, so its only marker is the subscription, on
            // Zenoh's control lane: a put still queued on the data lane could overtake
            // it. Its puts are all refused at the router, so what the watcher holds now
            // has nothing from it, unless that ordering let one slip past this check.
            None => {
                forge_puts().await;
                let declared = declare_tokens_and_marker().await;
                while let Ok(sample) = rx.try_recv() {
                    passed.insert(sample);
                }
                declared
            }
        };
        while let Ok(key) = alive_rx.try_recv() {
            tokens.insert(key);
        }
        drop(declared);
        let _ = within("close", session.close()).await;
    }

    let expected: BTreeSet<(String, String)> =
        guarded.iter().map(|(key, allowed)| (key.as_str().to_owned(), format!("from {allowed}"))).collect();
    let passed: BTreeSet<(String, String)> = passed.into_iter().filter(|(_, payload)| payload.starts_with("from ")).collect();
    let leaked: Vec<_> = passed.difference(&expected).collect();
    let refused: Vec<_> = expected.difference(&passed).collect();
    println!("{authentication:?}: {} puts passed, {} tokens seen", passed.len(), tokens.len());
    assert!(leaked.is_empty(), "{authentication:?}: the router let through puts it must refuse: {leaked:?}");
    assert!(refused.is_empty(), "{authentication:?}: the router refused puts the roles may make: {refused:?}");
    let expected_tokens: BTreeSet<String> = ALIVE
        .iter()
        .filter_map(|(alive_role, login)| {
            login.map(|login| keys::alive(&cell, *alive_role, &NodeId::new(format!("forged-by-{login}")).unwrap()).unwrap().to_string())
        })
        .collect();
    assert_eq!(tokens, expected_tokens, "{authentication:?}: liveliness tokens the router let through");

    drop(subscribers);
    let _ = within("close", watcher.close()).await;
    router.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn through_the_login_router_each_role_puts_only_its_own_keys() {
    forgeries_never_pass(Authentication::Logins, "policylogins").await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn through_the_tls_router_each_certificate_puts_only_its_roles_keys() {
    forgeries_never_pass(Authentication::Certificates, "policytls").await;
}

/// The two shipped routers grant the same rights: their rules and policies are the same,
/// and each has a subject per role, by user name in one and by common name in the other.
#[test]
fn the_login_and_tls_routers_carry_the_same_rules() {
    let read = |name: &str| zenoh::Config::from_file(shapeservo_tests::routers::repo().join("deploy/zenoh").join(name)).unwrap();
    let (logins, tls) = (read("router-acl.json5"), read("router-tls.json5"));
    for part in ["access_control/rules", "access_control/policies", "access_control/default_permission"] {
        assert_eq!(logins.get_json(part).unwrap(), tls.get_json(part).unwrap(), "{part} differs");
    }
    let subjects = |config: &zenoh::Config, field: &str| -> Vec<(String, Vec<String>)> {
        let json: serde_json::Value = serde_json::from_str(&config.get_json("access_control/subjects").unwrap()).unwrap();
        json.as_array()
            .unwrap()
            .iter()
            .map(|s| {
                let names = s[field].as_array().unwrap_or_else(|| panic!("subject {s} has no {field}"));
                (s["id"].as_str().unwrap().to_owned(), names.iter().map(|n| n.as_str().unwrap().to_owned()).collect())
            })
            .collect()
    };
    let by_role: Vec<(String, Vec<String>)> = ROLES.iter().map(|r| (r.to_string(), vec![r.to_string()])).collect();
    assert_eq!(subjects(&logins, "usernames"), by_role);
    assert_eq!(subjects(&tls, "cert_common_names"), by_role);
}
