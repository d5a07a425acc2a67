//! The controller's side of RTDE v2, for the test server alone.
//!
//! Written from the package tables of UR's "Real-Time Data Exchange (RTDE) Guide"
//! (sections "Header", "RTDE_REQUEST_PROTOCOL_VERSION" … "RTDE_CONTROL_PACKAGE_PAUSE"
//! and "Data types") without using [`crate::rtde::wire`]. The client's codec and this
//! one meet only on the socket, so a byte the client puts in the wrong place is seen
//! here as a protocol error (`ServerSnapshot::client_errors`), and a byte the client
//! reads from the wrong place fails the client's own checks, instead of both sides
//! making the same mistake.
//!
//! The guide gives every number as big-endian ("network byte order") and every
//! package as `uint16 package size` (header included), `uint8 package type`, payload.

/// Package types, by the decimal value the guide lists for each.
pub mod package_type {
    /// RTDE_REQUEST_PROTOCOL_VERSION.
    pub const REQUEST_PROTOCOL_VERSION: u8 = 86;
    /// RTDE_GET_URCONTROL_VERSION.
    pub const GET_URCONTROL_VERSION: u8 = 118;
    /// RTDE_TEXT_MESSAGE.
    pub const TEXT_MESSAGE: u8 = 77;
    /// RTDE_DATA_PACKAGE.
    pub const DATA_PACKAGE: u8 = 85;
    /// RTDE_CONTROL_PACKAGE_SETUP_OUTPUTS.
    pub const SETUP_OUTPUTS: u8 = 79;
    /// RTDE_CONTROL_PACKAGE_SETUP_INPUTS.
    pub const SETUP_INPUTS: u8 = 73;
    /// RTDE_CONTROL_PACKAGE_START.
    pub const START: u8 = 83;
    /// RTDE_CONTROL_PACKAGE_PAUSE.
    pub const PAUSE: u8 = 80;
}

/// The protocol version the guide's v2 packages belong to.
pub const PROTOCOL_VERSION: u16 = 2;

/// The guide's "Data types" table: the type names a setup reply uses, and their
/// serialised widths in bytes.
const DATA_TYPES: [(&str, usize); 10] = [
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

/// Width in bytes of the type named `label`, if the guide lists it.
pub fn width_of(label: &str) -> Option<usize> {
    DATA_TYPES.iter().find(|(name, _)| *name == label).map(|(_, width)| *width)
}

/// One package ready to write: the size (header of 3 bytes included), the type,
/// the payload. `None` when the payload cannot fit the 16-bit size.
pub fn frame(package_type: u8, payload: &[u8]) -> Option<Vec<u8>> {
    let size = u16::try_from(payload.len() + 3).ok()?;
    let mut bytes = Vec::with_capacity(usize::from(size));
    bytes.push((size >> 8) as u8);
    bytes.push((size & 0xff) as u8);
    bytes.push(package_type);
    bytes.extend_from_slice(payload);
    Some(bytes)
}

/// Cuts a byte stream into packages.
#[derive(Debug, Default)]
pub struct Deframer {
    pending: Vec<u8>,
}

impl Deframer {
    /// Appends bytes read from the socket.
    pub fn feed(&mut self, bytes: &[u8]) {
        self.pending.extend_from_slice(bytes);
    }

    /// The next whole package as (type, payload), `Ok(None)` while one is still
    /// arriving, and an error for a size field that cannot hold the header.
    pub fn pop(&mut self) -> Result<Option<(u8, Vec<u8>)>, String> {
        let [hi, lo, package_type, ..] = self.pending[..] else {
            return Ok(None);
        };
        let size = usize::from(hi) << 8 | usize::from(lo);
        if size < 3 {
            return Err(format!("client sent a package of size {size}, below its own 3-byte header"));
        }
        if self.pending.len() < size {
            return Ok(None);
        }
        let payload = self.pending[3..size].to_vec();
        self.pending.drain(..size);
        Ok(Some((package_type, payload)))
    }
}

/// The payload of RTDE_REQUEST_PROTOCOL_VERSION: `uint16 protocol version`.
pub fn parse_protocol_request(payload: &[u8]) -> Result<u16, String> {
    match payload {
        &[hi, lo] => Ok(u16::from(hi) << 8 | u16::from(lo)),
        other => Err(format!("protocol version request of {} bytes, not 2", other.len())),
    }
}

/// The payload of a v2 RTDE_CONTROL_PACKAGE_SETUP_OUTPUTS: `double output frequency`,
/// then `string variable names` (comma-separated, to the end of the package).
pub fn parse_output_setup(payload: &[u8]) -> Result<(f64, Vec<String>), String> {
    if payload.len() < 8 {
        return Err(format!("output setup of {} bytes has no 8-byte frequency", payload.len()));
    }
    let mut frequency = [0u8; 8];
    frequency.copy_from_slice(&payload[..8]);
    Ok((f64::from_bits(u64::from_be_bytes(frequency)), names(&payload[8..], "output setup")?))
}

/// The payload of RTDE_CONTROL_PACKAGE_SETUP_INPUTS: `string variable names`.
pub fn parse_input_setup(payload: &[u8]) -> Result<Vec<String>, String> {
    names(payload, "input setup")
}

fn names(bytes: &[u8], what: &str) -> Result<Vec<String>, String> {
    let text = std::str::from_utf8(bytes).map_err(|_| format!("{what}: variable names are not UTF-8"))?;
    if text.is_empty() {
        return Err(format!("{what} names no variable"));
    }
    Ok(text.split(',').map(str::to_owned).collect())
}

/// The reply to RTDE_REQUEST_PROTOCOL_VERSION, START or PAUSE: `uint8 accepted`.
pub fn accepted(yes: bool) -> Vec<u8> {
    vec![if yes { 1 } else { 0 }]
}

/// The reply to RTDE_GET_URCONTROL_VERSION: `uint32 major, minor, bugfix, build`.
pub fn version_reply([major, minor, bugfix, build]: [u32; 4]) -> Vec<u8> {
    let mut out = Vec::with_capacity(16);
    for part in [major, minor, bugfix, build] {
        out.extend_from_slice(&part.to_be_bytes());
    }
    out
}

/// The reply to a setup request: `uint8 recipe id`, then the variable types
/// (or `NOT_FOUND` / `IN_USE`) comma-separated.
pub fn setup_reply(recipe_id: u8, labels: &[&str]) -> Vec<u8> {
    let mut out = vec![recipe_id];
    for (i, label) in labels.iter().enumerate() {
        if i > 0 {
            out.push(b',');
        }
        out.extend_from_slice(label.as_bytes());
    }
    out
}

/// A v2 RTDE_TEXT_MESSAGE: `uint8 message length`, message, `uint8 source length`,
/// source, `uint8 warning level` (0 exception, 1 error, 2 warning, 3 info).
pub fn text_message(message: &str, source: &str, level: u8) -> Vec<u8> {
    let mut out = Vec::new();
    for text in [message, source] {
        let bytes = &text.as_bytes()[..text.len().min(255)];
        out.push(bytes.len() as u8);
        out.extend_from_slice(bytes);
    }
    out.push(level);
    out
}

/// A register value the client wrote.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Written {
    /// `DOUBLE`.
    Double(f64),
    /// `INT32`.
    Int(i32),
    /// `BOOL` (0 false, anything else true) or `UINT8`.
    Byte(u8),
}

/// Reads an input RTDE_DATA_PACKAGE (`uint8 recipe id`, then each variable in
/// recipe order) against the recipe `(id, [(name, type)])` the controller set up.
pub fn parse_inputs(payload: &[u8], recipe_id: u8, fields: &[(String, &'static str)]) -> Result<Vec<(String, Written)>, String> {
    let Some((&id, mut rest)) = payload.split_first() else {
        return Err("input data package without a recipe id".into());
    };
    if id != recipe_id {
        return Err(format!("input data package for recipe {id}, the input recipe is {recipe_id}"));
    }
    let mut out = Vec::with_capacity(fields.len());
    for (name, label) in fields {
        let width = width_of(label).ok_or_else(|| format!("input {name} has no known type {label}"))?;
        if rest.len() < width {
            return Err(format!("input data package ends inside {name} ({label}, {width} bytes)"));
        }
        let (bytes, tail) = rest.split_at(width);
        rest = tail;
        let value = match *label {
            "DOUBLE" => Written::Double(f64::from_bits(u64::from_be_bytes(bytes.try_into().map_err(|_| "width")?))),
            "INT32" => Written::Int(i32::from_be_bytes(bytes.try_into().map_err(|_| "width")?)),
            "BOOL" | "UINT8" => Written::Byte(bytes[0]),
            other => return Err(format!("input {name} of type {other}: no such input register")),
        };
        out.push((name.clone(), value));
    }
    if !rest.is_empty() {
        return Err(format!("input data package has {} bytes past its last variable", rest.len()));
    }
    Ok(out)
}

/// Appends a `DOUBLE`.
pub fn put_double(out: &mut Vec<u8>, v: f64) {
    out.extend_from_slice(&v.to_bits().to_be_bytes());
}

/// Appends a 4-byte integer (`INT32` or `UINT32`) given as its 32 bits.
pub fn put_word(out: &mut Vec<u8>, bits: u32) {
    out.extend_from_slice(&bits.to_be_bytes());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_and_deframes_packages_split_anywhere() {
        let start = frame(package_type::START, &[]).unwrap();
        assert_eq!(start, [0x00, 0x03, 0x53]);
        let mut version = frame(package_type::REQUEST_PROTOCOL_VERSION, &[0, 2]).unwrap();
        assert_eq!(version, [0x00, 0x05, 0x56, 0x00, 0x02]);
        version.extend_from_slice(&start);
        let mut d = Deframer::default();
        let mut got = Vec::new();
        for b in &version {
            d.feed(std::slice::from_ref(b));
            while let Some(p) = d.pop().unwrap() {
                got.push(p);
            }
        }
        assert_eq!(got, [(package_type::REQUEST_PROTOCOL_VERSION, vec![0, 2]), (package_type::START, vec![])]);
        d.feed(&[0, 1, 0]);
        assert!(d.pop().unwrap_err().contains("size 1"));
    }

    #[test]
    fn inputs_are_read_by_the_recipe_and_their_length_is_checked() {
        let fields = vec![("input_double_register_24".to_owned(), "DOUBLE"), ("input_int_register_24".to_owned(), "INT32")];
        let mut payload = vec![3];
        put_double(&mut payload, -0.5);
        put_word(&mut payload, (-7i32) as u32);
        let read = parse_inputs(&payload, 3, &fields).unwrap();
        assert_eq!(read[0].1, Written::Double(-0.5));
        assert_eq!(read[1].1, Written::Int(-7));
        assert!(parse_inputs(&payload, 2, &fields).unwrap_err().contains("recipe 3"));
        assert!(parse_inputs(&payload[..10], 3, &fields).unwrap_err().contains("ends inside input_int_register_24"));
        let mut long = payload.clone();
        long.push(0);
        assert!(parse_inputs(&long, 3, &fields).unwrap_err().contains("1 bytes past"));
    }
}
