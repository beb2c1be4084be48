//! The MCAP records drive reads, parsed from a record body with every
//! length checked against the bytes that are really there before anything
//! is allocated. (The `mcap` crate's parser reserves whatever a length
//! field claims, so one flipped bit became a multi-gigabyte allocation;
//! tests/fuzz.rs found it.) Writing still uses the `mcap` crate.

use std::collections::BTreeMap;

pub mod op {
    pub const FOOTER: u8 = 0x02;
    pub const HEADER: u8 = 0x01;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const METADATA: u8 = 0x0C;
    pub const DATA_END: u8 = 0x0F;
}

/// Every record opens with an opcode and the little-endian u64 length of
/// its body.
pub const RECORD_HEADER_LEN: usize = 9;

/// A record's opcode and body length, from its first 9 bytes.
pub fn record_header(head: &[u8; RECORD_HEADER_LEN]) -> (u8, u64) {
    (head[0], u64::from_le_bytes(head[1..].try_into().expect("8 bytes")))
}

pub enum Record<'a> {
    Header { profile: String, library: String },
    Schema { id: u16, name: String, encoding: String, data: &'a [u8] },
    Channel { id: u16, schema_id: u16, topic: String, message_encoding: String },
    Message { channel_id: u16, log_time: u64, data: &'a [u8] },
    Chunk(Chunk<'a>),
    Metadata { name: String, metadata: BTreeMap<String, String> },
    /// Anything else (indexes, statistics, attachments): not needed to read messages.
    Other,
}

pub struct Chunk<'a> {
    pub uncompressed_size: u64,
    pub uncompressed_crc: u32,
    pub compression: String,
    pub records: &'a [u8],
}

/// Bounds-checked little-endian reads over one record body.
struct Body<'a> {
    buf: &'a [u8],
    pos: usize,
    what: &'static str,
}

impl<'a> Body<'a> {
    fn take(&mut self, n: u64, field: &str) -> Result<&'a [u8], String> {
        let left = self.buf.len() - self.pos;
        if n > left as u64 {
            return Err(format!("{} {field} needs {n} bytes at byte {} of the record, only {left} remain", self.what, self.pos));
        }
        let out = &self.buf[self.pos..self.pos + n as usize];
        self.pos += n as usize;
        Ok(out)
    }
    fn u16(&mut self, field: &str) -> Result<u16, String> {
        Ok(u16::from_le_bytes(self.take(2, field)?.try_into().expect("2 bytes")))
    }
    fn u32(&mut self, field: &str) -> Result<u32, String> {
        Ok(u32::from_le_bytes(self.take(4, field)?.try_into().expect("4 bytes")))
    }
    fn u64(&mut self, field: &str) -> Result<u64, String> {
        Ok(u64::from_le_bytes(self.take(8, field)?.try_into().expect("8 bytes")))
    }
    fn string(&mut self, field: &str) -> Result<String, String> {
        let n = self.u32(field)?;
        let bytes = self.take(n as u64, field)?;
        String::from_utf8(bytes.to_vec()).map_err(|_| format!("{} {field} is not UTF-8", self.what))
    }
    fn bytes32(&mut self, field: &str) -> Result<&'a [u8], String> {
        let n = self.u32(field)?;
        self.take(n as u64, field)
    }
    fn map(&mut self, field: &str) -> Result<BTreeMap<String, String>, String> {
        let n = self.u32(field)?;
        let mut inner = Body { buf: self.take(n as u64, field)?, pos: 0, what: self.what };
        let mut out = BTreeMap::new();
        while inner.pos < inner.buf.len() {
            let k = inner.string(field)?;
            let v = inner.string(field)?;
            out.insert(k, v);
        }
        Ok(out)
    }
    fn rest(&mut self) -> &'a [u8] {
        let out = &self.buf[self.pos..];
        self.pos = self.buf.len();
        out
    }
}

/// Parses one record body; the error says which field of which record is short.
pub fn parse(opcode: u8, body: &[u8]) -> Result<Record<'_>, String> {
    let what = match opcode {
        op::HEADER => "header",
        op::SCHEMA => "schema",
        op::CHANNEL => "channel",
        op::MESSAGE => "message",
        op::CHUNK => "chunk",
        op::METADATA => "metadata",
        _ => return Ok(Record::Other),
    };
    let mut b = Body { buf: body, pos: 0, what };
    Ok(match opcode {
        op::HEADER => Record::Header { profile: b.string("profile")?, library: b.string("library")? },
        op::SCHEMA => Record::Schema { id: b.u16("id")?, name: b.string("name")?, encoding: b.string("encoding")?, data: b.bytes32("data")? },
        op::CHANNEL => {
            let id = b.u16("id")?;
            let schema_id = b.u16("schema id")?;
            let topic = b.string("topic")?;
            let message_encoding = b.string("message encoding")?;
            b.map("metadata")?;
            Record::Channel { id, schema_id, topic, message_encoding }
        }
        op::MESSAGE => {
            let channel_id = b.u16("channel id")?;
            let _sequence = b.u32("sequence")?;
            let log_time = b.u64("log time")?;
            let _publish_time = b.u64("publish time")?;
            Record::Message { channel_id, log_time, data: b.rest() }
        }
        op::CHUNK => {
            let _start = b.u64("start time")?;
            let _end = b.u64("end time")?;
            let uncompressed_size = b.u64("uncompressed size")?;
            let uncompressed_crc = b.u32("uncompressed crc")?;
            let compression = b.string("compression")?;
            let n = b.u64("records length")?;
            Record::Chunk(Chunk { uncompressed_size, uncompressed_crc, compression, records: b.take(n, "records")? })
        }
        _ => Record::Metadata { name: b.string("name")?, metadata: b.map("metadata")? },
    })
}

/// The payload offset inside a message record body (channel id, sequence, two times).
pub const MESSAGE_HEADER_LEN: u64 = 2 + 4 + 8 + 8;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_fields_are_errors_naming_the_field() {
        // A schema whose name claims 1000 bytes.
        let mut body = vec![1, 0];
        body.extend_from_slice(&1000u32.to_le_bytes());
        body.extend_from_slice(b"abc");
        let e = parse(op::SCHEMA, &body).err().unwrap();
        assert!(e.contains("schema name needs 1000 bytes"), "{e}");
        // A message with only a channel id.
        assert!(parse(op::MESSAGE, &[1, 0]).err().unwrap().contains("message sequence"));
    }
}
