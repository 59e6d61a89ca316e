//! CDR (little-endian, the encapsulation ROS 2 uses): a writer and a bounds-checked reader.
//!
//! The payload starts with the 4-byte encapsulation header `00 01 00 00` (CDR_LE); every
//! primitive is aligned to its own size (at most 8) counted from the byte after that header;
//! strings are a u32 length that counts the terminating NUL, the bytes and the NUL; sequences
//! are a u32 count and their elements.

/// CDR_LE encapsulation, options 0.
pub const ENCAPSULATION_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// A sequence longer than this is refused on decoding (no allocation on a garbage count).
pub const MAX_SEQUENCE: usize = 1 << 20;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CdrError {
    #[error("truncated CDR: {needed} bytes needed at offset {at}, {len} in the payload")]
    Truncated { at: usize, needed: usize, len: usize },
    #[error("not little-endian CDR: encapsulation header {0:02x?}")]
    Encapsulation([u8; 4]),
    #[error("string at offset {at} is not NUL-terminated UTF-8")]
    BadString { at: usize },
    #[error("sequence of {count} at offset {at} is longer than {MAX_SEQUENCE}")]
    TooLong { at: usize, count: usize },
    #[error("{0}")]
    Invalid(String),
}

#[derive(Debug, Default, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl CdrWriter {
    pub fn new() -> Self {
        Self { buf: ENCAPSULATION_LE.to_vec() }
    }
    fn align(&mut self, n: usize) {
        while !(self.buf.len() - 4).is_multiple_of(n) {
            self.buf.push(0);
        }
    }
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }
    pub fn bool(&mut self, v: bool) {
        self.buf.push(u8::from(v));
    }
    pub fn i8(&mut self, v: i8) {
        self.buf.push(v as u8);
    }
    pub fn i16(&mut self, v: i16) {
        self.align(2);
        self.buf.extend(v.to_le_bytes());
    }
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend(v.to_le_bytes());
    }
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend(v.to_le_bytes());
    }
    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend(v.to_le_bytes());
    }
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend(v.to_le_bytes());
    }
    pub fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.buf.extend(s.as_bytes());
        self.buf.push(0);
    }
    /// A sequence's length; the caller writes the elements.
    pub fn len(&mut self, n: usize) {
        self.u32(n as u32);
    }
    pub fn bytes(&mut self, b: &[u8]) {
        self.len(b.len());
        self.buf.extend(b);
    }
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

#[derive(Debug, Clone)]
pub struct CdrReader<'a> {
    buf: &'a [u8],
    at: usize,
}

impl<'a> CdrReader<'a> {
    /// Checks the encapsulation header.
    pub fn new(buf: &'a [u8]) -> Result<Self, CdrError> {
        if buf.len() < 4 {
            return Err(CdrError::Truncated { at: 0, needed: 4, len: buf.len() });
        }
        let head = [buf[0], buf[1], buf[2], buf[3]];
        if head[..2] != ENCAPSULATION_LE[..2] {
            return Err(CdrError::Encapsulation(head));
        }
        Ok(Self { buf, at: 4 })
    }
    fn align(&mut self, n: usize) {
        let rel = self.at - 4;
        self.at += (n - rel % n) % n;
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8], CdrError> {
        if self.at + n > self.buf.len() {
            return Err(CdrError::Truncated { at: self.at, needed: n, len: self.buf.len() });
        }
        let s = &self.buf[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }
    pub fn u8(&mut self) -> Result<u8, CdrError> {
        Ok(self.take(1)?[0])
    }
    pub fn bool(&mut self) -> Result<bool, CdrError> {
        Ok(self.u8()? != 0)
    }
    pub fn i8(&mut self) -> Result<i8, CdrError> {
        Ok(self.u8()? as i8)
    }
    pub fn i16(&mut self) -> Result<i16, CdrError> {
        self.align(2);
        Ok(i16::from_le_bytes(self.take(2)?.try_into().expect("2 bytes")))
    }
    pub fn i32(&mut self) -> Result<i32, CdrError> {
        self.align(4);
        Ok(i32::from_le_bytes(self.take(4)?.try_into().expect("4 bytes")))
    }
    pub fn u32(&mut self) -> Result<u32, CdrError> {
        self.align(4);
        Ok(u32::from_le_bytes(self.take(4)?.try_into().expect("4 bytes")))
    }
    pub fn f32(&mut self) -> Result<f32, CdrError> {
        self.align(4);
        Ok(f32::from_le_bytes(self.take(4)?.try_into().expect("4 bytes")))
    }
    pub fn f64(&mut self) -> Result<f64, CdrError> {
        self.align(8);
        Ok(f64::from_le_bytes(self.take(8)?.try_into().expect("8 bytes")))
    }
    pub fn string(&mut self) -> Result<String, CdrError> {
        let n = self.u32()? as usize;
        let at = self.at;
        if n == 0 {
            return Err(CdrError::BadString { at });
        }
        let b = self.take(n)?;
        if b[n - 1] != 0 {
            return Err(CdrError::BadString { at });
        }
        String::from_utf8(b[..n - 1].to_vec()).map_err(|_| CdrError::BadString { at })
    }
    /// A sequence's length, refused above [`MAX_SEQUENCE`] or beyond what the payload can hold
    /// at `min_element` bytes an element.
    pub fn len(&mut self, min_element: usize) -> Result<usize, CdrError> {
        let n = self.u32()? as usize;
        let at = self.at;
        if n > MAX_SEQUENCE || n.saturating_mul(min_element.max(1)) > self.buf.len() - at {
            return Err(CdrError::TooLong { at, count: n });
        }
        Ok(n)
    }
    pub fn bytes(&mut self) -> Result<Vec<u8>, CdrError> {
        let n = self.len(1)?;
        Ok(self.take(n)?.to_vec())
    }
    pub fn offset(&self) -> usize {
        self.at
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_strings_and_round_trip() {
        let mut w = CdrWriter::new();
        w.u8(7);
        w.f64(1.5);
        w.string("ab");
        w.i32(-3);
        let b = w.finish();
        // header, u8, 7 pad, f64, u32 len 3, "ab\0", pad 1, i32
        assert_eq!(b.len(), 4 + 1 + 7 + 8 + 4 + 3 + 1 + 4);
        let mut r = CdrReader::new(&b).unwrap();
        assert_eq!(
            (r.u8().unwrap(), r.f64().unwrap(), r.string().unwrap(), r.i32().unwrap()),
            (7, 1.5, "ab".into(), -3)
        );
        assert!(matches!(r.u8(), Err(CdrError::Truncated { .. })));
    }

    #[test]
    fn garbage_is_an_error_not_a_panic_or_a_huge_allocation() {
        assert!(matches!(CdrReader::new(&[0, 1]), Err(CdrError::Truncated { .. })));
        assert!(matches!(CdrReader::new(&[0, 0, 0, 0]), Err(CdrError::Encapsulation(_))));
        let mut r = CdrReader::new(&[0, 1, 0, 0, 0xff, 0xff, 0xff, 0x7f]).unwrap();
        assert!(matches!(r.len(1), Err(CdrError::TooLong { .. })));
        let mut r = CdrReader::new(&[0, 1, 0, 0, 3, 0, 0, 0, b'a', b'b', b'c']).unwrap();
        assert!(matches!(r.string(), Err(CdrError::BadString { .. })));
    }
}
