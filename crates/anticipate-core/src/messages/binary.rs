//! Little-endian readers and writers shared by the binary messages (forecast, voxels): every
//! truncation is a `Malformed` error naming the schema, the field and the byte offset.

use super::DecodeError;

pub(crate) struct Reader<'a> {
    pub schema: &'static str,
    pub bytes: &'a [u8],
    pub at: usize,
}

impl<'a> Reader<'a> {
    pub fn new(schema: &'static str, bytes: &'a [u8]) -> Self {
        Self { schema, bytes, at: 0 }
    }
    pub fn malformed(&self, reason: String) -> DecodeError {
        DecodeError::Malformed { schema: self.schema, reason }
    }
    pub fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], DecodeError> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.bytes.len()).ok_or_else(|| {
            self.malformed(format!("truncated at byte {} reading {what} ({} bytes in all)", self.at, self.bytes.len()))
        })?;
        let s = &self.bytes[self.at..end];
        self.at = end;
        Ok(s)
    }
    pub fn u16(&mut self, what: &str) -> Result<u16, DecodeError> {
        Ok(u16::from_le_bytes(self.take(2, what)?.try_into().unwrap()))
    }
    pub fn u64(&mut self, what: &str) -> Result<u64, DecodeError> {
        Ok(u64::from_le_bytes(self.take(8, what)?.try_into().unwrap()))
    }
    pub fn f32(&mut self, what: &str) -> Result<f32, DecodeError> {
        Ok(f32::from_le_bytes(self.take(4, what)?.try_into().unwrap()))
    }
    pub fn f64(&mut self, what: &str) -> Result<f64, DecodeError> {
        Ok(f64::from_le_bytes(self.take(8, what)?.try_into().unwrap()))
    }
    pub fn string(&mut self, what: &str) -> Result<String, DecodeError> {
        let n = self.u16(what)? as usize;
        let b = self.take(n, what)?;
        String::from_utf8(b.to_vec()).map_err(|_| self.malformed(format!("{what} is not UTF-8")))
    }
    pub fn f32s(&mut self, n: usize, what: &str) -> Result<Vec<f32>, DecodeError> {
        let b = self.take(n.saturating_mul(4), what)?;
        Ok(b.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect())
    }
    /// As many half-precision values as `base` has, each added to its value of `base` (in f32,
    /// as the encoder subtracted them).
    pub fn half_offsets(&mut self, base: &[f32], what: &str) -> Result<Vec<f32>, DecodeError> {
        use half::slice::{HalfBitsSliceExt, HalfFloatSliceExt};
        let b = self.take(base.len().saturating_mul(2), what)?;
        let bits: Vec<u16> = b.chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]])).collect();
        // The slice conversion uses the CPU's F16C where it has it: value by value, the scalar
        // conversion made a forecast's decoding 3× slower.
        let mut out = vec![0.0f32; base.len()];
        bits.reinterpret_cast::<half::f16>().convert_to_f32_slice(&mut out);
        out.iter_mut().zip(base).for_each(|(x, m)| *x += m);
        Ok(out)
    }
    /// The magic and the version, checked.
    pub fn header(&mut self, magic: &[u8; 4], version: u16) -> Result<(), DecodeError> {
        self.header_from(magic, version, version).map(|_| ())
    }
    /// The magic and a version from `oldest` to `newest` (which one: returned).
    pub fn header_from(&mut self, magic: &[u8; 4], oldest: u16, newest: u16) -> Result<u16, DecodeError> {
        let m = self.take(4, "magic")?;
        if m != magic {
            return Err(self.malformed(format!("bad magic {m:02x?}, expected `{}`", String::from_utf8_lossy(magic))));
        }
        let found = self.u16("version")?;
        if !(oldest..=newest).contains(&found) {
            return Err(DecodeError::UnsupportedVersion {
                schema: self.schema,
                found: found as u64,
                supported: newest,
            });
        }
        Ok(found)
    }
    /// Nothing may follow the last field.
    pub fn finish(&self) -> Result<(), DecodeError> {
        match self.bytes.len() - self.at {
            0 => Ok(()),
            n => Err(self.malformed(format!("{n} trailing bytes after the last field"))),
        }
    }
}

/// A u16-length-prefixed UTF-8 string. One longer than 65535 bytes is cut at the last whole
/// character that fits, so what is written still decodes (cutting mid-character would make
/// the whole message undecodable). Names reach here through the intake's bound on key chunks
/// (`keys::MAX_CHUNK_BYTES`), far below it.
pub(crate) fn put_str(out: &mut Vec<u8>, s: &str) {
    let mut n = s.len().min(u16::MAX as usize);
    while !s.is_char_boundary(n) {
        n -= 1;
    }
    out.extend_from_slice(&(n as u16).to_le_bytes());
    out.extend_from_slice(&s.as_bytes()[..n]);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_string_past_the_length_prefix_is_cut_on_a_character() {
        // 65535 is inside the 3-byte `€` that starts at 65534.
        let s = format!("{}€€", "a".repeat(65534));
        let mut out = Vec::new();
        put_str(&mut out, &s);
        let back = Reader::new("test", &out).string("s").unwrap();
        assert_eq!(back, "a".repeat(65534));
    }
}
