//! RTDE byte layout, as documented by Universal Robots: every package is
//! `u16 size (big-endian, header included) | u8 type | payload`, and every
//! number in a payload is big-endian. This module only encodes and decodes;
//! it does no I/O, so it can be checked byte for byte (`tests/rtde_bytes.rs` holds
//! fixtures transcribed from UR's RTDE guide). The test server does not use it: it has
//! its own codec (`testing::controller_wire`).

use crate::error::RobotError;

/// The controller's RTDE port.
pub const RTDE_PORT: u16 = 30004;
/// The protocol version this crate speaks (v2: output frequency in the
/// output setup, recipe ids in data packages).
pub const PROTOCOL_VERSION: u16 = 2;
/// Bytes of the package header.
pub const HEADER_LEN: usize = 3;
/// Largest payload a package can carry (the size field is a u16).
pub const MAX_PAYLOAD_LEN: usize = u16::MAX as usize - HEADER_LEN;

/// `RTDE_REQUEST_PROTOCOL_VERSION`, 'V'.
pub const REQUEST_PROTOCOL_VERSION: u8 = b'V';
/// `RTDE_GET_URCONTROL_VERSION`, 'v'.
pub const GET_URCONTROL_VERSION: u8 = b'v';
/// `RTDE_TEXT_MESSAGE`, 'M'.
pub const TEXT_MESSAGE: u8 = b'M';
/// `RTDE_DATA_PACKAGE`, 'U'.
pub const DATA_PACKAGE: u8 = b'U';
/// `RTDE_CONTROL_PACKAGE_SETUP_OUTPUTS`, 'O'.
pub const CONTROL_PACKAGE_SETUP_OUTPUTS: u8 = b'O';
/// `RTDE_CONTROL_PACKAGE_SETUP_INPUTS`, 'I'.
pub const CONTROL_PACKAGE_SETUP_INPUTS: u8 = b'I';
/// `RTDE_CONTROL_PACKAGE_START`, 'S'.
pub const CONTROL_PACKAGE_START: u8 = b'S';
/// `RTDE_CONTROL_PACKAGE_PAUSE`, 'P'.
pub const CONTROL_PACKAGE_PAUSE: u8 = b'P';

/// Whether `t` is one of the eight documented package types.
pub fn is_known_type(t: u8) -> bool {
    matches!(
        t,
        REQUEST_PROTOCOL_VERSION
            | GET_URCONTROL_VERSION
            | TEXT_MESSAGE
            | DATA_PACKAGE
            | CONTROL_PACKAGE_SETUP_OUTPUTS
            | CONTROL_PACKAGE_SETUP_INPUTS
            | CONTROL_PACKAGE_START
            | CONTROL_PACKAGE_PAUSE
    )
}

/// One package: type byte and payload.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Package {
    /// Package type byte.
    pub kind: u8,
    /// Payload after the header.
    pub payload: Vec<u8>,
}

/// Header plus payload, ready to write.
pub fn encode_package(kind: u8, payload: &[u8]) -> Result<Vec<u8>, RobotError> {
    if payload.len() > MAX_PAYLOAD_LEN {
        return Err(RobotError::Protocol(format!(
            "payload of {} bytes does not fit an RTDE package",
            payload.len()
        )));
    }
    let size = (payload.len() + HEADER_LEN) as u16;
    let mut out = Vec::with_capacity(payload.len() + HEADER_LEN);
    out.extend_from_slice(&size.to_be_bytes());
    out.push(kind);
    out.extend_from_slice(payload);
    Ok(out)
}

/// Reassembles packages from a byte stream that arrives in arbitrary chunks.
#[derive(Debug, Default, Clone)]
pub struct PackageBuffer {
    bytes: Vec<u8>,
}

impl PackageBuffer {
    /// An empty buffer.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends received bytes.
    pub fn push(&mut self, chunk: &[u8]) {
        self.bytes.extend_from_slice(chunk);
    }

    /// Bytes held that do not yet form a whole package.
    pub fn pending_len(&self) -> usize {
        self.bytes.len()
    }

    /// Removes and returns the next whole package, `Ok(None)` if more bytes
    /// are needed. A size field below the header length is unrecoverable
    /// (the stream has lost its framing) and is an error.
    pub fn next_package(&mut self) -> Result<Option<Package>, RobotError> {
        if self.bytes.len() < HEADER_LEN {
            return Ok(None);
        }
        let size = u16::from_be_bytes([self.bytes[0], self.bytes[1]]) as usize;
        if size < HEADER_LEN {
            return Err(RobotError::Malformed(format!(
                "package size field {size} is smaller than the {HEADER_LEN}-byte header"
            )));
        }
        if self.bytes.len() < size {
            return Ok(None);
        }
        let kind = self.bytes[2];
        let payload = self.bytes[HEADER_LEN..size].to_vec();
        self.bytes.drain(..size);
        Ok(Some(Package { kind, payload }))
    }
}

/// Cursor over a payload that turns every short read into a clear error.
#[derive(Debug)]
pub struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
    what: &'static str,
}

impl<'a> Reader<'a> {
    /// Reads `bytes`, naming them `what` in errors.
    pub fn new(bytes: &'a [u8], what: &'static str) -> Self {
        Self { bytes, pos: 0, what }
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], RobotError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.bytes.len()).ok_or_else(|| {
            RobotError::Malformed(format!(
                "{} truncated: needed {n} bytes at offset {}, payload has {}",
                self.what,
                self.pos,
                self.bytes.len()
            ))
        })?;
        let s = &self.bytes[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N], RobotError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }

    /// u8.
    pub fn u8(&mut self) -> Result<u8, RobotError> {
        Ok(self.array::<1>()?[0])
    }
    /// Big-endian u16.
    pub fn u16(&mut self) -> Result<u16, RobotError> {
        Ok(u16::from_be_bytes(self.array()?))
    }
    /// Big-endian u32.
    pub fn u32(&mut self) -> Result<u32, RobotError> {
        Ok(u32::from_be_bytes(self.array()?))
    }
    /// Big-endian i32.
    pub fn i32(&mut self) -> Result<i32, RobotError> {
        Ok(i32::from_be_bytes(self.array()?))
    }
    /// Big-endian u64.
    pub fn u64(&mut self) -> Result<u64, RobotError> {
        Ok(u64::from_be_bytes(self.array()?))
    }
    /// Big-endian IEEE-754 double.
    pub fn f64(&mut self) -> Result<f64, RobotError> {
        Ok(f64::from_be_bytes(self.array()?))
    }
    /// Everything left, as UTF-8.
    pub fn rest_str(&mut self) -> Result<String, RobotError> {
        let rest = self.take(self.bytes.len() - self.pos)?;
        utf8(rest, self.what)
    }
    /// A string prefixed by a u8 length (text messages, protocol v2).
    pub fn short_str(&mut self) -> Result<String, RobotError> {
        let n = self.u8()? as usize;
        let s = self.take(n)?;
        utf8(s, self.what)
    }
    /// Fails unless every byte was consumed.
    pub fn finish(self) -> Result<(), RobotError> {
        if self.pos == self.bytes.len() {
            Ok(())
        } else {
            Err(RobotError::Malformed(format!(
                "{} has {} trailing bytes",
                self.what,
                self.bytes.len() - self.pos
            )))
        }
    }
}

fn utf8(bytes: &[u8], what: &'static str) -> Result<String, RobotError> {
    String::from_utf8(bytes.to_vec())
        .map_err(|_| RobotError::Malformed(format!("{what} contains a string that is not UTF-8")))
}

/// RTDE field types (the strings the controller returns in setup replies).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FieldType {
    /// `BOOL`, one byte 0/1.
    Bool,
    /// `UINT8`.
    Uint8,
    /// `UINT32`.
    Uint32,
    /// `UINT64`.
    Uint64,
    /// `INT32`.
    Int32,
    /// `DOUBLE`.
    Double,
    /// `VECTOR3D`, 3 doubles.
    Vector3d,
    /// `VECTOR6D`, 6 doubles.
    Vector6d,
    /// `VECTOR6INT32`, 6 i32.
    Vector6Int32,
    /// `VECTOR6UINT32`, 6 u32.
    Vector6Uint32,
}

impl FieldType {
    /// Every type RTDE names.
    pub const ALL: [FieldType; 10] = [
        FieldType::Bool,
        FieldType::Uint8,
        FieldType::Uint32,
        FieldType::Uint64,
        FieldType::Int32,
        FieldType::Double,
        FieldType::Vector3d,
        FieldType::Vector6d,
        FieldType::Vector6Int32,
        FieldType::Vector6Uint32,
    ];

    /// The protocol's name for the type.
    pub fn name(self) -> &'static str {
        match self {
            FieldType::Bool => "BOOL",
            FieldType::Uint8 => "UINT8",
            FieldType::Uint32 => "UINT32",
            FieldType::Uint64 => "UINT64",
            FieldType::Int32 => "INT32",
            FieldType::Double => "DOUBLE",
            FieldType::Vector3d => "VECTOR3D",
            FieldType::Vector6d => "VECTOR6D",
            FieldType::Vector6Int32 => "VECTOR6INT32",
            FieldType::Vector6Uint32 => "VECTOR6UINT32",
        }
    }

    /// Parses a type name; `None` for `NOT_FOUND`, `IN_USE` or anything else.
    pub fn from_name(name: &str) -> Option<Self> {
        Some(match name {
            "BOOL" => FieldType::Bool,
            "UINT8" => FieldType::Uint8,
            "UINT32" => FieldType::Uint32,
            "UINT64" => FieldType::Uint64,
            "INT32" => FieldType::Int32,
            "DOUBLE" => FieldType::Double,
            "VECTOR3D" => FieldType::Vector3d,
            "VECTOR6D" => FieldType::Vector6d,
            "VECTOR6INT32" => FieldType::Vector6Int32,
            "VECTOR6UINT32" => FieldType::Vector6Uint32,
            _ => return None,
        })
    }

    /// Encoded size in bytes.
    pub fn size(self) -> usize {
        match self {
            FieldType::Bool | FieldType::Uint8 => 1,
            FieldType::Uint32 | FieldType::Int32 => 4,
            FieldType::Uint64 | FieldType::Double => 8,
            FieldType::Vector3d => 24,
            FieldType::Vector6d => 48,
            FieldType::Vector6Int32 | FieldType::Vector6Uint32 => 24,
        }
    }
}

/// A decoded field value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FieldValue {
    /// `BOOL`.
    Bool(bool),
    /// `UINT8`.
    Uint8(u8),
    /// `UINT32`.
    Uint32(u32),
    /// `UINT64`.
    Uint64(u64),
    /// `INT32`.
    Int32(i32),
    /// `DOUBLE`.
    Double(f64),
    /// `VECTOR3D`.
    Vector3d([f64; 3]),
    /// `VECTOR6D`.
    Vector6d([f64; 6]),
    /// `VECTOR6INT32`.
    Vector6Int32([i32; 6]),
    /// `VECTOR6UINT32`.
    Vector6Uint32([u32; 6]),
}

impl FieldValue {
    /// The value's type.
    pub fn field_type(&self) -> FieldType {
        match self {
            FieldValue::Bool(_) => FieldType::Bool,
            FieldValue::Uint8(_) => FieldType::Uint8,
            FieldValue::Uint32(_) => FieldType::Uint32,
            FieldValue::Uint64(_) => FieldType::Uint64,
            FieldValue::Int32(_) => FieldType::Int32,
            FieldValue::Double(_) => FieldType::Double,
            FieldValue::Vector3d(_) => FieldType::Vector3d,
            FieldValue::Vector6d(_) => FieldType::Vector6d,
            FieldValue::Vector6Int32(_) => FieldType::Vector6Int32,
            FieldValue::Vector6Uint32(_) => FieldType::Vector6Uint32,
        }
    }

    fn encode_into(&self, out: &mut Vec<u8>) {
        match self {
            FieldValue::Bool(b) => out.push(u8::from(*b)),
            FieldValue::Uint8(v) => out.push(*v),
            FieldValue::Uint32(v) => out.extend_from_slice(&v.to_be_bytes()),
            FieldValue::Uint64(v) => out.extend_from_slice(&v.to_be_bytes()),
            FieldValue::Int32(v) => out.extend_from_slice(&v.to_be_bytes()),
            FieldValue::Double(v) => out.extend_from_slice(&v.to_be_bytes()),
            FieldValue::Vector3d(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            FieldValue::Vector6d(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            FieldValue::Vector6Int32(v) => {
                v.iter().for_each(|x| out.extend_from_slice(&x.to_be_bytes()))
            }
            FieldValue::Vector6Uint32(v) => {
                v.iter().for_each(|x| out.extend_from_slice(&x.to_be_bytes()))
            }
        }
    }

    fn decode(t: FieldType, r: &mut Reader<'_>) -> Result<Self, RobotError> {
        Ok(match t {
            FieldType::Bool => match r.u8()? {
                0 => FieldValue::Bool(false),
                1 => FieldValue::Bool(true),
                other => {
                    return Err(RobotError::Malformed(format!("BOOL field holds {other}")));
                }
            },
            FieldType::Uint8 => FieldValue::Uint8(r.u8()?),
            FieldType::Uint32 => FieldValue::Uint32(r.u32()?),
            FieldType::Uint64 => FieldValue::Uint64(r.u64()?),
            FieldType::Int32 => FieldValue::Int32(r.i32()?),
            FieldType::Double => FieldValue::Double(r.f64()?),
            FieldType::Vector3d => FieldValue::Vector3d([r.f64()?, r.f64()?, r.f64()?]),
            FieldType::Vector6d => FieldValue::Vector6d([
                r.f64()?,
                r.f64()?,
                r.f64()?,
                r.f64()?,
                r.f64()?,
                r.f64()?,
            ]),
            FieldType::Vector6Int32 => FieldValue::Vector6Int32([
                r.i32()?,
                r.i32()?,
                r.i32()?,
                r.i32()?,
                r.i32()?,
                r.i32()?,
            ]),
            FieldType::Vector6Uint32 => FieldValue::Vector6Uint32([
                r.u32()?,
                r.u32()?,
                r.u32()?,
                r.u32()?,
                r.u32()?,
                r.u32()?,
            ]),
        })
    }
}

/// A negotiated recipe: the id the controller assigned and the field types
/// in order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recipe {
    /// Recipe id from the setup reply.
    pub id: u8,
    /// Variable names, in order.
    pub names: Vec<String>,
    /// Their types, in the same order.
    pub types: Vec<FieldType>,
}

impl Recipe {
    /// Payload length of a data package for this recipe, recipe id included.
    pub fn data_len(&self) -> usize {
        1 + self.types.iter().map(|t| t.size()).sum::<usize>()
    }

    /// Data package payload: recipe id, then the values. The values must
    /// match the recipe's types one for one.
    pub fn encode_data(&self, values: &[FieldValue]) -> Result<Vec<u8>, RobotError> {
        if values.len() != self.types.len()
            || values.iter().zip(&self.types).any(|(v, t)| v.field_type() != *t)
        {
            return Err(RobotError::Protocol(format!(
                "values do not match recipe {} ({} fields)",
                self.id,
                self.types.len()
            )));
        }
        let mut out = Vec::with_capacity(self.data_len());
        out.push(self.id);
        values.iter().for_each(|v| v.encode_into(&mut out));
        Ok(out)
    }

    /// Decodes a data package payload, checking recipe id and exact length.
    pub fn decode_data(&self, payload: &[u8]) -> Result<Vec<FieldValue>, RobotError> {
        let mut r = Reader::new(payload, "data package");
        let id = r.u8()?;
        if id != self.id {
            return Err(RobotError::Malformed(format!(
                "data package has recipe id {id}, expected {}",
                self.id
            )));
        }
        if payload.len() != self.data_len() {
            return Err(RobotError::Malformed(format!(
                "data package for recipe {id} has {} bytes, expected {}",
                payload.len(),
                self.data_len()
            )));
        }
        let values = self
            .types
            .iter()
            .map(|t| FieldValue::decode(*t, &mut r))
            .collect::<Result<Vec<_>, _>>()?;
        r.finish()?;
        Ok(values)
    }
}

/// Controller software version from `RTDE_GET_URCONTROL_VERSION`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ControllerVersion {
    /// Major version: 3 = CB3, 5 = e-Series (and later majors keep 500 Hz).
    pub major: u32,
    /// Minor version.
    pub minor: u32,
    /// Bug-fix version.
    pub bugfix: u32,
    /// Build number.
    pub build: u32,
}

impl ControllerVersion {
    /// Highest RTDE output frequency of this controller generation (Hz):
    /// 125 Hz on CB3 (major 3), 500 Hz on e-Series and later (major ≥ 5).
    pub fn max_frequency_hz(&self) -> f64 {
        if self.major >= 5 { 500.0 } else { 125.0 }
    }

    /// Encodes the reply payload (four big-endian u32).
    pub fn encode(&self) -> Vec<u8> {
        [self.major, self.minor, self.bugfix, self.build]
            .iter()
            .flat_map(|v| v.to_be_bytes())
            .collect()
    }

    /// Decodes the reply payload.
    pub fn decode(payload: &[u8]) -> Result<Self, RobotError> {
        let mut r = Reader::new(payload, "controller version reply");
        let v = Self { major: r.u32()?, minor: r.u32()?, bugfix: r.u32()?, build: r.u32()? };
        r.finish()?;
        Ok(v)
    }
}

impl std::fmt::Display for ControllerVersion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}.{}.{}.{}", self.major, self.minor, self.bugfix, self.build)
    }
}

/// Severity of a text message (protocol v2 warning level).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TextLevel {
    /// 0: exception.
    Exception,
    /// 1: error.
    Error,
    /// 2: warning.
    Warning,
    /// 3: info.
    Info,
}

/// A v2 `RTDE_TEXT_MESSAGE`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TextMessage {
    /// Message text.
    pub message: String,
    /// Source of the message.
    pub source: String,
    /// Severity.
    pub level: TextLevel,
}

impl TextMessage {
    /// Encodes: u8 length + message, u8 length + source, u8 level. Strings
    /// longer than 255 bytes are cut at a character boundary.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::new();
        for s in [&self.message, &self.source] {
            let mut end = s.len().min(255);
            while !s.is_char_boundary(end) {
                end -= 1;
            }
            out.push(end as u8);
            out.extend_from_slice(&s.as_bytes()[..end]);
        }
        out.push(match self.level {
            TextLevel::Exception => 0,
            TextLevel::Error => 1,
            TextLevel::Warning => 2,
            TextLevel::Info => 3,
        });
        out
    }

    /// Decodes a v2 text message.
    pub fn decode(payload: &[u8]) -> Result<Self, RobotError> {
        let mut r = Reader::new(payload, "text message");
        let message = r.short_str()?;
        let source = r.short_str()?;
        let level = match r.u8()? {
            0 => TextLevel::Exception,
            1 => TextLevel::Error,
            2 => TextLevel::Warning,
            3 => TextLevel::Info,
            other => {
                return Err(RobotError::Malformed(format!("text message level {other}")));
            }
        };
        r.finish()?;
        Ok(Self { message, source, level })
    }
}

/// Payload of a v2 output setup request: f64 frequency, comma-separated names.
pub fn encode_setup_outputs(frequency_hz: f64, names: &[&str]) -> Vec<u8> {
    let mut out = frequency_hz.to_be_bytes().to_vec();
    out.extend_from_slice(names.join(",").as_bytes());
    out
}

/// Decodes a v2 output setup request (server side).
pub fn decode_setup_outputs(payload: &[u8]) -> Result<(f64, Vec<String>), RobotError> {
    let mut r = Reader::new(payload, "output setup request");
    let f = r.f64()?;
    let names = r.rest_str()?;
    Ok((f, split_names(&names)))
}

/// Payload of an input setup request: comma-separated names.
pub fn encode_setup_inputs(names: &[&str]) -> Vec<u8> {
    names.join(",").into_bytes()
}

/// Decodes an input setup request (server side).
pub fn decode_setup_inputs(payload: &[u8]) -> Result<Vec<String>, RobotError> {
    let mut r = Reader::new(payload, "input setup request");
    Ok(split_names(&r.rest_str()?))
}

fn split_names(s: &str) -> Vec<String> {
    if s.is_empty() { Vec::new() } else { s.split(',').map(str::to_owned).collect() }
}

/// Payload of a setup reply: recipe id, comma-separated type names (or
/// `NOT_FOUND` / `IN_USE` in place of a type).
pub fn encode_setup_reply(recipe_id: u8, types: &[&str]) -> Vec<u8> {
    let mut out = vec![recipe_id];
    out.extend_from_slice(types.join(",").as_bytes());
    out
}

/// Decodes a setup reply into the recipe id and the raw type names.
pub fn decode_setup_reply(payload: &[u8]) -> Result<(u8, Vec<String>), RobotError> {
    let mut r = Reader::new(payload, "setup reply");
    let id = r.u8()?;
    let types = r.rest_str()?;
    Ok((id, split_names(&types)))
}

/// Decodes a one-byte "accepted" reply (protocol version, start, pause).
pub fn decode_accepted(payload: &[u8], what: &'static str) -> Result<bool, RobotError> {
    let mut r = Reader::new(payload, what);
    let v = r.u8()?;
    r.finish()?;
    match v {
        0 => Ok(false),
        1 => Ok(true),
        other => Err(RobotError::Malformed(format!("{what} holds {other}, expected 0 or 1"))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // Byte layouts written out by hand from the documented format, so that a
    // mistake shared by the client and the test server would still show.
    #[test]
    fn request_protocol_version_bytes() {
        let bytes = encode_package(REQUEST_PROTOCOL_VERSION, &2u16.to_be_bytes()).unwrap();
        assert_eq!(bytes, vec![0x00, 0x05, 0x56, 0x00, 0x02]);
    }

    #[test]
    fn setup_outputs_bytes() {
        let payload = encode_setup_outputs(125.0, &["timestamp", "robot_mode"]);
        let bytes = encode_package(CONTROL_PACKAGE_SETUP_OUTPUTS, &payload).unwrap();
        let mut expected = vec![0x00, 3 + 8 + 20, b'O'];
        expected.extend_from_slice(&[0x40, 0x5f, 0x40, 0, 0, 0, 0, 0]); // 125.0
        expected.extend_from_slice(b"timestamp,robot_mode");
        assert_eq!(bytes, expected);
    }

    #[test]
    fn data_package_round_trip_and_layout() {
        let recipe = Recipe {
            id: 1,
            names: vec!["a".into(), "b".into()],
            types: vec![FieldType::Int32, FieldType::Double],
        };
        let payload = recipe.encode_data(&[FieldValue::Int32(-2), FieldValue::Double(1.5)]).unwrap();
        assert_eq!(payload, vec![1, 0xff, 0xff, 0xff, 0xfe, 0x3f, 0xf8, 0, 0, 0, 0, 0, 0]);
        let values = recipe.decode_data(&payload).unwrap();
        assert_eq!(values, vec![FieldValue::Int32(-2), FieldValue::Double(1.5)]);
    }

    #[test]
    fn data_package_errors_are_clear() {
        let recipe = Recipe { id: 3, names: vec!["x".into()], types: vec![FieldType::Vector6d] };
        let good = recipe.encode_data(&[FieldValue::Vector6d([0.0; 6])]).unwrap();
        let e = recipe.decode_data(&good[..20]).unwrap_err();
        assert!(e.to_string().contains("expected 49"), "{e}");
        let mut wrong_id = good.clone();
        wrong_id[0] = 4;
        assert!(recipe.decode_data(&wrong_id).unwrap_err().to_string().contains("recipe id 4"));
        assert!(recipe.decode_data(&[]).is_err());
        let mut long = good;
        long.push(0);
        assert!(recipe.decode_data(&long).is_err());
    }

    #[test]
    fn package_buffer_reassembles_chunks_and_rejects_bad_sizes() {
        let a = encode_package(CONTROL_PACKAGE_START, &[1]).unwrap();
        let b = encode_package(TEXT_MESSAGE, &[0, 0, 3]).unwrap();
        let stream: Vec<u8> = a.iter().chain(&b).copied().collect();
        let mut buf = PackageBuffer::new();
        let mut got = Vec::new();
        for byte in stream {
            buf.push(&[byte]);
            while let Some(p) = buf.next_package().unwrap() {
                got.push(p);
            }
        }
        assert_eq!(got.len(), 2);
        assert_eq!(got[0], Package { kind: b'S', payload: vec![1] });
        assert_eq!(got[1].kind, b'M');

        let mut bad = PackageBuffer::new();
        bad.push(&[0, 2, b'U']);
        assert!(matches!(bad.next_package(), Err(RobotError::Malformed(_))));
    }

    #[test]
    fn text_message_round_trip_and_truncation() {
        let m = TextMessage { message: "hi".into(), source: "ctl".into(), level: TextLevel::Warning };
        let bytes = m.encode();
        assert_eq!(bytes, vec![2, b'h', b'i', 3, b'c', b't', b'l', 2]);
        assert_eq!(TextMessage::decode(&bytes).unwrap(), m);
        assert!(TextMessage::decode(&[5, b'h']).is_err());
        assert!(TextMessage::decode(&[0, 0, 9]).is_err());
    }

    #[test]
    fn controller_version_and_accepted() {
        let v = ControllerVersion { major: 5, minor: 11, bugfix: 1, build: 108318 };
        assert_eq!(ControllerVersion::decode(&v.encode()).unwrap(), v);
        assert_eq!(v.max_frequency_hz(), 500.0);
        assert_eq!(ControllerVersion { major: 3, ..v }.max_frequency_hz(), 125.0);
        assert!(ControllerVersion::decode(&[0; 15]).is_err());
        assert!(decode_accepted(&[1], "start").unwrap());
        assert!(decode_accepted(&[7], "start").is_err());
        assert!(decode_accepted(&[], "start").is_err());
    }

    #[test]
    fn type_names_round_trip() {
        for t in FieldType::ALL {
            assert_eq!(FieldType::from_name(t.name()), Some(t));
        }
        assert_eq!(FieldType::from_name("NOT_FOUND"), None);
        assert_eq!(FieldType::from_name("IN_USE"), None);
    }
}
