//! CDR (XCDR1, little-endian) as ROS 2 puts it on the wire: the 4-byte encapsulation
//! header `00 01 00 00`, then each primitive aligned to its own size counted from the
//! first byte after the header; strings as a u32 length that counts the trailing NUL;
//! sequences as a u32 count, then the elements.

/// The encapsulation header of little-endian plain CDR.
pub const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Builds one CDR payload.
#[derive(Debug, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        Self::new()
    }
}

impl CdrWriter {
    pub fn new() -> Self {
        Self { buf: CDR_LE.to_vec() }
    }

    fn align(&mut self, n: usize) {
        while !(self.buf.len() - CDR_LE.len()).is_multiple_of(n) {
            self.buf.push(0);
        }
    }

    pub fn u8(&mut self, v: u8) -> &mut Self {
        self.buf.push(v);
        self
    }

    pub fn bool(&mut self, v: bool) -> &mut Self {
        self.u8(u8::from(v))
    }

    pub fn u32(&mut self, v: u32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    pub fn i32(&mut self, v: i32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    pub fn f64(&mut self, v: f64) -> &mut Self {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// A sequence's element count. Lengths past u32 cannot occur here: every message is
    /// bounded far below (protocol limits).
    pub fn len(&mut self, n: usize) -> &mut Self {
        self.u32(u32::try_from(n).unwrap_or(u32::MAX))
    }

    pub fn string(&mut self, s: &str) -> &mut Self {
        self.len(s.len() + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
        self
    }

    /// A `uint8[]`.
    pub fn bytes(&mut self, b: &[u8]) -> &mut Self {
        self.len(b.len());
        self.buf.extend_from_slice(b);
        self
    }

    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

/// Why a CDR payload was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    #[error("a CDR payload needs its 4-byte encapsulation header; got {0} bytes")]
    NoHeader(usize),
    #[error("encapsulation {0:02x?} is not little-endian plain CDR (00 01)")]
    Encapsulation([u8; 2]),
    #[error("the payload ends inside {0}")]
    Truncated(&'static str),
    #[error("{0} is not valid UTF-8 or lacks its NUL")]
    BadString(&'static str),
    #[error("{what}: {count} elements do not fit in the {left} bytes left")]
    TooLong { what: &'static str, count: usize, left: usize },
}

/// Reads one CDR payload, field by field.
#[derive(Debug, Clone)]
pub struct CdrReader<'a> {
    data: &'a [u8],
    at: usize,
}

impl<'a> CdrReader<'a> {
    /// Checks the encapsulation header (little-endian plain CDR only).
    pub fn new(payload: &'a [u8]) -> Result<Self, CdrError> {
        let header: [u8; 4] = payload.get(..4).and_then(|h| h.try_into().ok()).ok_or(CdrError::NoHeader(payload.len()))?;
        if header[..2] != CDR_LE[..2] {
            return Err(CdrError::Encapsulation([header[0], header[1]]));
        }
        Ok(Self { data: &payload[4..], at: 0 })
    }

    fn take(&mut self, n: usize, align: usize, what: &'static str) -> Result<&'a [u8], CdrError> {
        let start = self.at.next_multiple_of(align);
        let end = start.checked_add(n).filter(|e| *e <= self.data.len()).ok_or(CdrError::Truncated(what))?;
        self.at = end;
        Ok(&self.data[start..end])
    }

    pub fn u32(&mut self, what: &'static str) -> Result<u32, CdrError> {
        let b = self.take(4, 4, what)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    pub fn f64(&mut self, what: &'static str) -> Result<f64, CdrError> {
        let b = self.take(8, 8, what)?;
        let mut bytes = [0u8; 8];
        bytes.copy_from_slice(b);
        Ok(f64::from_le_bytes(bytes))
    }

    /// A sequence count, checked against what is left (each element at least `min_size`
    /// bytes), so that a forged count cannot make the reader allocate.
    pub fn len(&mut self, what: &'static str, min_size: usize) -> Result<usize, CdrError> {
        let count = self.u32(what)? as usize;
        let left = self.data.len() - self.at;
        if count.saturating_mul(min_size.max(1)) > left {
            return Err(CdrError::TooLong { what, count, left });
        }
        Ok(count)
    }

    pub fn string(&mut self, what: &'static str) -> Result<String, CdrError> {
        let n = self.len(what, 1)?;
        let b = self.take(n, 1, what)?;
        match b.split_last() {
            Some((0, text)) => std::str::from_utf8(text).map(str::to_owned).map_err(|_| CdrError::BadString(what)),
            _ => Err(CdrError::BadString(what)),
        }
    }

    /// Whether every byte was read.
    pub fn at_end(&self) -> bool {
        self.at == self.data.len()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// The worked example of a `std_msgs/Header` with stamp {1, 2} and frame `map`.
    #[test]
    fn a_header_is_laid_out_as_ros_2_lays_it_out() {
        let mut w = CdrWriter::new();
        w.i32(1).u32(2).string("map");
        assert_eq!(w.finish(), [0, 1, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0, 4, 0, 0, 0, b'm', b'a', b'p', 0]);
    }

    #[test]
    fn doubles_align_to_eight_after_the_header() {
        let mut w = CdrWriter::new();
        w.u32(1).f64(1.0);
        let bytes = w.finish();
        assert_eq!(bytes.len(), 4 + 4 + 4 + 8);
        let mut r = CdrReader::new(&bytes).unwrap();
        assert_eq!(r.u32("n").unwrap(), 1);
        assert_eq!(r.f64("x").unwrap(), 1.0);
        assert!(r.at_end());
    }

    #[test]
    fn bad_payloads_are_refused_with_what_is_wrong() {
        assert_eq!(CdrReader::new(&[0, 1]).unwrap_err(), CdrError::NoHeader(2));
        assert_eq!(CdrReader::new(&[0, 0, 0, 0]).unwrap_err(), CdrError::Encapsulation([0, 0]));
        let mut r = CdrReader::new(&[0, 1, 0, 0, 0xff, 0xff, 0xff, 0x7f]).unwrap();
        assert!(matches!(r.len("data", 8), Err(CdrError::TooLong { .. })));
        let mut r = CdrReader::new(&[0, 1, 0, 0, 2, 0, 0, 0, b'a', b'b']).unwrap();
        assert_eq!(r.string("label").unwrap_err(), CdrError::BadString("label"));
        let mut r = CdrReader::new(&[0, 1, 0, 0, 1, 0]).unwrap();
        assert_eq!(r.u32("size").unwrap_err(), CdrError::Truncated("size"));
    }
}
