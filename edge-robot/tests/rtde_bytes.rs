//! RTDE packages as bytes, checked from both ends.
//!
//! UR's "Real-Time Data Exchange (RTDE) Guide" gives each package as a table of fields
//! (`uint16 package size`, `uint8 package type`, then the payload's fields, all
//! big-endian) and no byte dumps, so each fixture below is one of those tables filled
//! in with values and written out byte by byte, with the guide's section named. Every
//! fixture is checked four ways: the client's codec (`rtde::wire`) and the test
//! controller's own codec (`testing::controller_wire`, written apart from it) must
//! each produce these bytes for the direction they send, and read them back to the
//! values for the direction they receive.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use shapeservo_edge_robot::rtde::wire::{
    self, ControllerVersion, FieldType, FieldValue, PackageBuffer, Recipe, TextLevel, TextMessage,
};
use shapeservo_edge_robot::testing::controller_wire::{self as controller, Deframer, Written, package_type};

/// Parses "00 05 56 …" (spaces and line breaks ignored).
fn hex(text: &str) -> Vec<u8> {
    let digits: Vec<char> = text.chars().filter(|c| !c.is_whitespace()).collect();
    assert!(digits.len().is_multiple_of(2), "odd number of hex digits in {text}");
    digits
        .chunks(2)
        .map(|pair| u8::from_str_radix(&pair.iter().collect::<String>(), 16).unwrap())
        .collect()
}

/// The client's reading of one whole package.
fn client_reads(bytes: &[u8]) -> (u8, Vec<u8>) {
    let mut buffer = PackageBuffer::new();
    buffer.push(bytes);
    let package = buffer.next_package().unwrap().expect("a whole package");
    assert_eq!(buffer.pending_len(), 0, "bytes left after the package");
    (package.kind, package.payload)
}

/// The controller's reading of one whole package.
fn controller_reads(bytes: &[u8]) -> (u8, Vec<u8>) {
    let mut deframer = Deframer::default();
    deframer.feed(bytes);
    let package = deframer.pop().unwrap().expect("a whole package");
    assert!(deframer.pop().unwrap().is_none(), "bytes left after the package");
    package
}

/// Both codecs frame `payload` as `bytes` and split `bytes` back into it.
fn both_frame(package: u8, payload: &[u8], bytes: &[u8]) {
    assert_eq!(wire::encode_package(package, payload).unwrap(), bytes, "client framing");
    assert_eq!(controller::frame(package, payload).unwrap(), bytes, "controller framing");
    assert_eq!(client_reads(bytes), (package, payload.to_vec()));
    assert_eq!(controller_reads(bytes), (package, payload.to_vec()));
}

/// "RTDE_REQUEST_PROTOCOL_VERSION": `uint16 protocol version`; its return, `uint8 accepted`.
#[test]
fn request_protocol_version_and_its_reply() {
    let request = hex("00 05 56 00 02");
    both_frame(86, &[0x00, 0x02], &request);
    let payload = wire::PROTOCOL_VERSION.to_be_bytes();
    assert_eq!(wire::encode_package(wire::REQUEST_PROTOCOL_VERSION, &payload).unwrap(), request);
    assert_eq!(controller::parse_protocol_request(&controller_reads(&request).1).unwrap(), 2);

    let accepted = hex("00 04 56 01");
    assert_eq!(controller::frame(package_type::REQUEST_PROTOCOL_VERSION, &controller::accepted(true)).unwrap(), accepted);
    assert!(wire::decode_accepted(&client_reads(&accepted).1, "reply").unwrap());
    let refused = hex("00 04 56 00");
    assert!(!wire::decode_accepted(&client_reads(&refused).1, "reply").unwrap());
}

/// "RTDE_GET_URCONTROL_VERSION": no payload; its return, `uint32 major, minor, bugfix, build`.
#[test]
fn get_urcontrol_version_and_its_reply() {
    both_frame(118, &[], &hex("00 03 76"));
    assert_eq!(wire::encode_package(wire::GET_URCONTROL_VERSION, &[]).unwrap(), hex("00 03 76"));

    // 5.11.6.108949 (108949 = 0x0001A995).
    let reply = hex("00 13 76  00 00 00 05  00 00 00 0B  00 00 00 06  00 01 A9 95");
    let version = [5, 11, 6, 108_949];
    assert_eq!(controller::frame(package_type::GET_URCONTROL_VERSION, &controller::version_reply(version)).unwrap(), reply);
    let decoded = ControllerVersion::decode(&client_reads(&reply).1).unwrap();
    assert_eq!(decoded, ControllerVersion { major: 5, minor: 11, bugfix: 6, build: 108_949 });
    assert_eq!(decoded.encode(), controller::version_reply(version));
}

/// "RTDE_CONTROL_PACKAGE_SETUP_OUTPUTS (protocol v. 2)": `double output frequency`,
/// `string variable names`; its return, `uint8 output recipe id`, `string variable types`.
#[test]
fn setup_outputs_and_its_reply() {
    // 500.0 = 0x407F400000000000; 25 bytes of names; size 3 + 8 + 25 = 36.
    let request = hex(
        "00 24 4F  40 7F 40 00 00 00 00 00
         74 69 6D 65 73 74 61 6D 70 2C 61 63 74 75 61 6C 5F 54 43 50 5F 70 6F 73 65",
    );
    let payload = wire::encode_setup_outputs(500.0, &["timestamp", "actual_TCP_pose"]);
    assert_eq!(wire::encode_package(wire::CONTROL_PACKAGE_SETUP_OUTPUTS, &payload).unwrap(), request);
    let (package, payload) = controller_reads(&request);
    assert_eq!(package, package_type::SETUP_OUTPUTS);
    assert_eq!(controller::parse_output_setup(&payload).unwrap(), (500.0, vec!["timestamp".into(), "actual_TCP_pose".into()]));

    // Recipe 1, "DOUBLE,VECTOR6D": size 3 + 1 + 15 = 19.
    let reply = hex("00 13 4F 01  44 4F 55 42 4C 45 2C 56 45 43 54 4F 52 36 44");
    assert_eq!(controller::frame(package_type::SETUP_OUTPUTS, &controller::setup_reply(1, &["DOUBLE", "VECTOR6D"])).unwrap(), reply);
    let (id, types) = wire::decode_setup_reply(&client_reads(&reply).1).unwrap();
    assert_eq!((id, types), (1, vec!["DOUBLE".to_owned(), "VECTOR6D".to_owned()]));
    assert_eq!(wire::encode_setup_reply(1, &["DOUBLE", "VECTOR6D"]), controller::setup_reply(1, &["DOUBLE", "VECTOR6D"]));
}

/// "RTDE_CONTROL_PACKAGE_SETUP_INPUTS": `string variable names`; its return,
/// `uint8 input recipe id`, `string variable types` with `IN_USE` for a taken register.
#[test]
fn setup_inputs_and_a_reply_naming_a_register_in_use() {
    let names = "input_double_register_24,input_int_register_24";
    let mut request = vec![0x00, (3 + names.len()) as u8, 0x49];
    request.extend_from_slice(names.as_bytes());
    assert_eq!(request[..3], hex("00 31 49"));
    let payload = wire::encode_setup_inputs(&["input_double_register_24", "input_int_register_24"]);
    assert_eq!(wire::encode_package(wire::CONTROL_PACKAGE_SETUP_INPUTS, &payload).unwrap(), request);
    assert_eq!(
        controller::parse_input_setup(&controller_reads(&request).1).unwrap(),
        ["input_double_register_24", "input_int_register_24"]
    );

    // Recipe 0 (refused), "IN_USE,INT32": size 3 + 1 + 12 = 16.
    let reply = hex("00 10 49 00  49 4E 5F 55 53 45 2C 49 4E 54 33 32");
    assert_eq!(controller::frame(package_type::SETUP_INPUTS, &controller::setup_reply(0, &["IN_USE", "INT32"])).unwrap(), reply);
    assert_eq!(wire::decode_setup_reply(&client_reads(&reply).1).unwrap(), (0, vec!["IN_USE".to_owned(), "INT32".to_owned()]));
}

/// "RTDE_CONTROL_PACKAGE_START" and "…_PAUSE": no payload; each returns `uint8 accepted`.
#[test]
fn start_and_pause_and_their_replies() {
    both_frame(83, &[], &hex("00 03 53"));
    both_frame(80, &[], &hex("00 03 50"));
    assert_eq!(wire::encode_package(wire::CONTROL_PACKAGE_START, &[]).unwrap(), hex("00 03 53"));
    assert_eq!(wire::encode_package(wire::CONTROL_PACKAGE_PAUSE, &[]).unwrap(), hex("00 03 50"));
    let started = hex("00 04 53 01");
    assert_eq!(controller::frame(package_type::START, &controller::accepted(true)).unwrap(), started);
    assert!(wire::decode_accepted(&client_reads(&started).1, "start").unwrap());
    // An accepted byte that is neither 0 nor 1 is refused, not read as "yes".
    assert!(wire::decode_accepted(&client_reads(&hex("00 04 53 02")).1, "start").is_err());
}

/// "RTDE_TEXT_MESSAGE (protocol v. 2)": `uint8 message length`, `string message`,
/// `uint8 source length`, `string source`, `uint8 warning level` (2 = warning).
#[test]
fn text_message() {
    let bytes = hex("00 0C 4D  02 68 69  04 52 54 44 45  02");
    assert_eq!(controller::frame(package_type::TEXT_MESSAGE, &controller::text_message("hi", "RTDE", 2)).unwrap(), bytes);
    let message = TextMessage::decode(&client_reads(&bytes).1).unwrap();
    assert_eq!(message, TextMessage { message: "hi".into(), source: "RTDE".into(), level: TextLevel::Warning });
    assert_eq!(message.encode(), controller::text_message("hi", "RTDE", 2));
    // A message length that runs past the package is refused.
    assert!(TextMessage::decode(&client_reads(&hex("00 07 4D 09 68 69 04")).1).is_err());
}

/// "RTDE_DATA_PACKAGE", from the controller: `uint8 recipe id`, then the outputs in
/// recipe order. This is the driver's own recipe: timestamp (DOUBLE),
/// actual_TCP_pose (VECTOR6D), robot_mode and safety_mode (INT32), runtime_state (UINT32).
#[test]
fn output_data_package_of_the_drivers_recipe() {
    let bytes = hex(
        "00 48 55 01
         3F F8 00 00 00 00 00 00
         3F E0 00 00 00 00 00 00  BF D0 00 00 00 00 00 00  3F C0 00 00 00 00 00 00
         00 00 00 00 00 00 00 00  40 09 21 FB 54 44 2D 18  00 00 00 00 00 00 00 00
         00 00 00 07  00 00 00 01  00 00 00 02",
    );
    let pi = std::f64::consts::PI;
    let mut payload = vec![1];
    controller::put_double(&mut payload, 1.5);
    for v in [0.5, -0.25, 0.125, 0.0, pi, 0.0] {
        controller::put_double(&mut payload, v);
    }
    for word in [7, 1, 2] {
        controller::put_word(&mut payload, word);
    }
    assert_eq!(controller::frame(package_type::DATA_PACKAGE, &payload).unwrap(), bytes);

    let recipe = Recipe {
        id: 1,
        names: ["timestamp", "actual_TCP_pose", "robot_mode", "safety_mode", "runtime_state"].map(String::from).to_vec(),
        types: shapeservo_edge_robot::rtde::client::OUTPUT_TYPES.to_vec(),
    };
    let (package, payload) = client_reads(&bytes);
    assert_eq!(package, wire::DATA_PACKAGE);
    let values = recipe.decode_data(&payload).unwrap();
    assert_eq!(
        values,
        [
            FieldValue::Double(1.5),
            FieldValue::Vector6d([0.5, -0.25, 0.125, 0.0, pi, 0.0]),
            FieldValue::Int32(7),
            FieldValue::Int32(1),
            FieldValue::Uint32(2),
        ]
    );
    assert_eq!(recipe.encode_data(&values).unwrap(), payload);
    // A recipe id the client never set up, and a package one byte short, are refused.
    let mut other = payload.clone();
    other[0] = 2;
    assert!(recipe.decode_data(&other).is_err());
    assert!(recipe.decode_data(&payload[..payload.len() - 1]).is_err());
}

/// "RTDE_DATA_PACKAGE", from the client: the driver's inputs, one twist register (DOUBLE)
/// and the mode word (INT32), in recipe 1.
#[test]
fn input_data_package() {
    // 0.01 = 0x3F847AE147AE147B; -1 = 0xFFFFFFFF; size 3 + 1 + 8 + 4 = 16.
    let bytes = hex("00 10 55 01  3F 84 7A E1 47 AE 14 7B  FF FF FF FF");
    let recipe = Recipe {
        id: 1,
        names: vec!["input_double_register_24".into(), "input_int_register_24".into()],
        types: vec![FieldType::Double, FieldType::Int32],
    };
    let payload = recipe.encode_data(&[FieldValue::Double(0.01), FieldValue::Int32(-1)]).unwrap();
    assert_eq!(wire::encode_package(wire::DATA_PACKAGE, &payload).unwrap(), bytes);
    let fields = vec![("input_double_register_24".to_owned(), "DOUBLE"), ("input_int_register_24".to_owned(), "INT32")];
    let (package, payload) = controller_reads(&bytes);
    assert_eq!(package, package_type::DATA_PACKAGE);
    let read = controller::parse_inputs(&payload, 1, &fields).unwrap();
    assert_eq!(read[0].1, Written::Double(0.01));
    assert_eq!(read[1].1, Written::Int(-1));
}

/// The guide's "Data types" table: the names both codecs use and their widths.
#[test]
fn data_types() {
    let table = [
        ("BOOL", 1),
        ("UINT8", 1),
        ("UINT32", 4),
        ("UINT64", 8),
        ("INT32", 4),
        ("DOUBLE", 8),
        ("VECTOR3D", 24),
        ("VECTOR6D", 48),
        ("VECTOR6INT32", 24),
        ("VECTOR6UINT32", 24),
    ];
    for (name, width) in table {
        let client = FieldType::from_name(name).unwrap_or_else(|| panic!("the client lacks {name}"));
        assert_eq!(client.size(), width, "{name}");
        assert_eq!(client.name(), name);
        assert_eq!(controller::width_of(name), Some(width), "{name}");
    }
    assert_eq!(FieldType::from_name("NOT_FOUND"), None);
    assert_eq!(controller::width_of("IN_USE"), None);
}
