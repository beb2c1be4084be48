//! ROS 2 CDR (XCDR1, little-endian plain CDR), the payload encoding of
//! rosbag2 MCAP files. Pure functions over bytes: no I/O, so decoding is
//! tested against real recordings and cannot touch a file.
//!
//! A payload starts with the 4-byte encapsulation header `00 01 00 00`;
//! alignment of every primitive counts from the byte after it. A string is
//! a u32 length that includes the terminating NUL, then the bytes; a
//! sequence is a u32 count, then its elements.

use thiserror::Error;

/// The only encapsulation drive reads and writes: CDR_LE.
const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

#[derive(Debug, Error, PartialEq)]
pub enum CdrError {
    #[error("payload of {0} bytes is too short for a CDR encapsulation header")]
    NoHeader(usize),
    #[error("CDR encapsulation {0:#06x} is not supported (only 0x0001, little-endian plain CDR)")]
    Encapsulation(u16),
    #[error("payload ends at byte {len} while reading {what} at offset {at}")]
    Truncated { what: &'static str, at: usize, len: usize },
    #[error("{what} at offset {at} is not valid: {why}")]
    Invalid { what: &'static str, at: usize, why: String },
}

pub struct CdrReader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> CdrReader<'a> {
    pub fn new(buf: &'a [u8]) -> Result<Self, CdrError> {
        if buf.len() < 4 {
            return Err(CdrError::NoHeader(buf.len()));
        }
        let kind = u16::from_be_bytes([buf[0], buf[1]]);
        if kind != 0x0001 {
            return Err(CdrError::Encapsulation(kind));
        }
        Ok(Self { buf, pos: 4 })
    }

    /// Byte offset in the whole payload, for error messages.
    pub fn offset(&self) -> usize {
        self.pos
    }

    fn align(&mut self, n: usize) {
        let rel = self.pos - 4;
        self.pos += (n - rel % n) % n;
    }

    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], CdrError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.buf.len());
        match end {
            Some(end) => {
                let s = &self.buf[self.pos..end];
                self.pos = end;
                Ok(s)
            }
            None => Err(CdrError::Truncated { what, at: self.pos, len: self.buf.len() }),
        }
    }

    fn fixed<const N: usize>(&mut self, what: &'static str) -> Result<[u8; N], CdrError> {
        self.align(N);
        Ok(self.take(N, what)?.try_into().expect("take returned N bytes"))
    }

    pub fn u8(&mut self) -> Result<u8, CdrError> {
        Ok(self.take(1, "uint8")?[0])
    }
    pub fn u32(&mut self) -> Result<u32, CdrError> {
        self.fixed::<4>("uint32").map(u32::from_le_bytes)
    }
    pub fn i32(&mut self) -> Result<i32, CdrError> {
        self.fixed::<4>("int32").map(i32::from_le_bytes)
    }
    pub fn f32(&mut self) -> Result<f32, CdrError> {
        self.fixed::<4>("float32").map(f32::from_le_bytes)
    }
    pub fn f64(&mut self) -> Result<f64, CdrError> {
        self.fixed::<8>("float64").map(f64::from_le_bytes)
    }

    pub fn string(&mut self) -> Result<String, CdrError> {
        let at = self.pos;
        let n = self.u32()? as usize;
        if n == 0 {
            // Some writers emit 0 for the empty string; accept it.
            return Ok(String::new());
        }
        let bytes = self.take(n, "string")?;
        let (text, nul) = bytes.split_at(n - 1);
        if nul != [0] {
            return Err(CdrError::Invalid { what: "string", at, why: "missing NUL terminator".into() });
        }
        String::from_utf8(text.to_vec()).map_err(|e| CdrError::Invalid { what: "string", at, why: e.to_string() })
    }

    /// `uint8[]`: borrowed, no copy (image payloads are large).
    pub fn bytes(&mut self) -> Result<&'a [u8], CdrError> {
        let n = self.u32()? as usize;
        self.take(n, "uint8[]")
    }

    pub fn f64_array<const N: usize>(&mut self) -> Result<[f64; N], CdrError> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f64()?;
        }
        Ok(out)
    }
}

#[derive(Default)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl CdrWriter {
    pub fn new() -> Self {
        Self::with_capacity(64)
    }

    pub fn with_capacity(n: usize) -> Self {
        let mut buf = Vec::with_capacity(n + 4);
        buf.extend_from_slice(&CDR_LE);
        Self { buf }
    }

    fn align(&mut self, n: usize) {
        let rel = self.buf.len() - 4;
        let pad = (n - rel % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }
    pub fn bytes(&mut self, b: &[u8]) {
        self.u32(b.len() as u32);
        self.buf.extend_from_slice(b);
    }
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_counts_from_after_the_header() {
        let mut w = CdrWriter::new();
        w.u8(7);
        w.f64(1.5); // 7 padding bytes after the u8
        w.string("ab");
        let b = w.finish();
        assert_eq!(&b[..4], &CDR_LE);
        assert_eq!(b.len(), 4 + 1 + 7 + 8 + 4 + 3);
        let mut r = CdrReader::new(&b).unwrap();
        assert_eq!(r.u8().unwrap(), 7);
        assert_eq!(r.f64().unwrap(), 1.5);
        assert_eq!(r.string().unwrap(), "ab");
    }

    #[test]
    fn rejects_big_endian_and_short_payloads() {
        assert_eq!(CdrReader::new(&[0, 0, 0, 0]).err(), Some(CdrError::Encapsulation(0)));
        assert_eq!(CdrReader::new(&[0, 1]).err(), Some(CdrError::NoHeader(2)));
        let mut r = CdrReader::new(&[0, 1, 0, 0, 200, 0, 0, 0, b'x']).unwrap();
        assert!(matches!(r.bytes(), Err(CdrError::Truncated { what: "uint8[]", .. })));
    }

    #[test]
    fn string_without_nul_is_an_error_not_a_panic() {
        let mut r = CdrReader::new(&[0, 1, 0, 0, 2, 0, 0, 0, b'a', b'b']).unwrap();
        assert!(matches!(r.string(), Err(CdrError::Invalid { .. })));
    }
}
