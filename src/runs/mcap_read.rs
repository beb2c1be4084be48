//! Reading MCAP files without holding them in memory.
//!
//! One linear pass over the top-level records ([`scan`]) reads schemas and
//! channels, opens each chunk (checking its CRC), and hands every message to
//! a callback together with a [`MsgLoc`] that says where its bytes live.
//! Later reads ([`ChunkReader::fetch`]) go straight to that chunk with a
//! positioned read: memory is bounded by a few chunks, whatever the size of
//! the file. The pass does not depend on the summary section, so a file cut
//! off mid-recording yields every complete message before the cut and a
//! warning, and files from writers that skip the summary read the same.

use std::collections::HashMap;
use std::fs::File;
use std::io::Read;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use super::mcap_records::{self, Record, op};

const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";
/// Records larger than this are treated as corruption rather than allocated.
const RECORD_LIMIT: u64 = 1 << 31;
/// Buffers are reserved up front only this far; beyond it they grow as data arrives.
const PREALLOC_LIMIT: u64 = 64 << 20;

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SchemaInfo {
    pub name: String,
    pub encoding: String,
    pub data: Vec<u8>,
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ChannelInfo {
    pub id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub schema: Option<Arc<SchemaInfo>>,
}

impl ChannelInfo {
    pub fn schema_name(&self) -> &str {
        self.schema.as_ref().map_or("", |s| s.name.as_str())
    }
}

/// Where a message's payload is: inside chunk `chunk` at `offset` of its
/// decompressed records, or (for unchunked files) at a file offset.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MsgLoc {
    Chunk { chunk: u32, offset: u32, len: u32 },
    File { offset: u64, len: u32 },
}

#[derive(Clone, Debug)]
pub struct ChunkRef {
    pub file_offset: u64,
    pub record_len: u64,
}

/// What a scan found that a user should hear about. Scanning goes on.
#[derive(Clone, Debug, PartialEq)]
pub enum ScanProblem {
    Truncated { offset: u64, file_len: u64 },
    BadChunkCrc { chunk_offset: u64, expected: u32, found: u32 },
    BadRecord { offset: u64, why: String },
    UndeclaredChannel { channel_id: u16, count: usize },
    UnsupportedCompression { chunk_offset: u64, compression: String },
}

impl std::fmt::Display for ScanProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ScanProblem::Truncated { offset, file_len } => write!(
                f,
                "file ends inside a record at byte {offset} of {file_len}: truncated recording; messages up to that point were read"
            ),
            ScanProblem::BadChunkCrc { chunk_offset, expected, found } => write!(
                f,
                "chunk at byte {chunk_offset}: CRC mismatch (recorded {expected:#010x}, computed {found:#010x}); its messages were skipped"
            ),
            ScanProblem::BadRecord { offset, why } => write!(f, "record at byte {offset}: {why}"),
            ScanProblem::UndeclaredChannel { channel_id, count } => {
                write!(f, "{count} message(s) on channel {channel_id}, which the file never declares; skipped")
            }
            ScanProblem::UnsupportedCompression { chunk_offset, compression } => {
                write!(f, "chunk at byte {chunk_offset}: compression '{compression}' is not supported; skipped")
            }
        }
    }
}

pub struct Scan {
    pub path: PathBuf,
    pub file_len: u64,
    pub profile: String,
    pub library: String,
    pub channels: HashMap<u16, Arc<ChannelInfo>>,
    pub chunks: Vec<ChunkRef>,
    pub metadata: Vec<(String, std::collections::BTreeMap<String, String>)>,
    pub problems: Vec<ScanProblem>,
    /// The data section ended properly (data-end or footer record found).
    pub complete: bool,
}

/// One message as the scan meets it. `data` borrows the scan's buffer.
pub struct ScannedMessage<'a> {
    pub channel: &'a Arc<ChannelInfo>,
    pub log_time: u64,
    pub loc: MsgLoc,
    pub data: &'a [u8],
}

fn open(path: &Path) -> Result<File> {
    // Read-only: input recordings are never modified.
    File::open(path).with_context(|| format!("opening {}", path.display()))
}

fn read_exact_at(f: &File, buf: &mut [u8], offset: u64, path: &Path) -> Result<()> {
    f.read_exact_at(buf, offset).with_context(|| format!("{}: reading {} bytes at offset {offset}", path.display(), buf.len()))
}

/// Decompresses a chunk. The output grows with what the stream really holds
/// (never preallocated from the header's claim, which a damaged file can set
/// to anything) and must match the declared size exactly.
fn decompress(compression: &str, data: &[u8], size: u64) -> Result<Vec<u8>> {
    if size > RECORD_LIMIT {
        bail!("chunk claims {size} uncompressed bytes (limit {RECORD_LIMIT})");
    }
    let mut out = Vec::with_capacity(size.min(PREALLOC_LIMIT) as usize);
    match compression {
        "" => out.extend_from_slice(data),
        "zstd" => {
            let mut dec = zstd::stream::read::Decoder::new(data).context("zstd")?;
            std::io::copy(&mut (&mut dec).take(size + 1), &mut out).context("zstd")?;
        }
        "lz4" => {
            let mut dec = lz4::Decoder::new(data).context("lz4")?;
            std::io::copy(&mut (&mut dec).take(size + 1), &mut out).context("lz4")?;
        }
        other => bail!("compression '{other}' is not supported"),
    }
    if out.len() as u64 != size {
        let got = if out.len() as u64 > size { format!("more than {size}") } else { out.len().to_string() };
        bail!("chunk declares {size} uncompressed bytes but holds {got}");
    }
    Ok(out)
}

/// Walks the records inside a decompressed chunk, or a file's top level.
/// Returns the offset where a record would overrun the buffer, if any.
fn records(buf: &[u8], mut each: impl FnMut(usize, u8, &[u8])) -> Option<usize> {
    let mut pos = 0usize;
    while pos < buf.len() {
        if buf.len() - pos < 9 {
            return Some(pos);
        }
        let opcode = buf[pos];
        let len = u64::from_le_bytes(buf[pos + 1..pos + 9].try_into().expect("8 bytes"));
        let start = pos + 9;
        if len > (buf.len() - start) as u64 {
            return Some(pos);
        }
        let end = start + len as usize;
        each(start, opcode, &buf[start..end]);
        pos = end;
    }
    None
}

/// The linear pass described in the module docs. `on_message` sees every
/// message in file order.
pub fn scan(path: &Path, mut on_message: impl FnMut(&ScannedMessage)) -> Result<Scan> {
    let f = open(path)?;
    let file_len = f.metadata().with_context(|| format!("reading the size of {}", path.display()))?.len();
    let mut magic = [0u8; 8];
    if file_len < 8 || f.read_exact_at(&mut magic, 0).is_err() || &magic != MAGIC {
        bail!("{}: not an MCAP file (no MCAP magic at byte 0)", path.display());
    }
    let mut s = Scan {
        path: path.to_path_buf(),
        file_len,
        profile: String::new(),
        library: String::new(),
        channels: HashMap::new(),
        chunks: Vec::new(),
        metadata: Vec::new(),
        problems: Vec::new(),
        complete: false,
    };
    let mut schemas: HashMap<u16, Arc<SchemaInfo>> = HashMap::new();
    let mut undeclared: HashMap<u16, usize> = HashMap::new();
    let mut pending: Vec<(u16, u16, String, String)> = Vec::new();
    // Channels declared in the summary are known up front, so a damaged
    // chunk that held their first declaration costs only its own messages.
    preread_summary(&f, file_len, &mut schemas, &mut pending);
    let mut offset = 8u64;
    let mut in_summary = false;
    let mut head = [0u8; 9];
    let mut body = Vec::new();

    // Schema/channel records may come inside chunks too, so both levels share this.
    let mut handle = |s: &mut Scan,
                      schemas: &mut HashMap<u16, Arc<SchemaInfo>>,
                      pending: &mut Vec<(u16, u16, String, String)>,
                      undeclared: &mut HashMap<u16, usize>,
                      record_at: u64,
                      opcode: u8,
                      data: &[u8],
                      loc: MsgLoc|
     -> Option<ScanProblem> {
        let rec = match mcap_records::parse(opcode, data) {
            Ok(r) => r,
            Err(why) => return Some(ScanProblem::BadRecord { offset: record_at, why }),
        };
        match rec {
            Record::Header { profile, library } => {
                s.profile = profile;
                s.library = library;
            }
            Record::Schema { id, name, encoding, data } => {
                schemas.insert(id, Arc::new(SchemaInfo { name, encoding, data: data.to_vec() }));
            }
            Record::Channel { id, schema_id, topic, message_encoding } => pending.push((id, schema_id, topic, message_encoding)),
            Record::Metadata { name, metadata } => s.metadata.push((name, metadata)),
            Record::Message { channel_id, log_time, data } => {
                for (id, schema_id, topic, enc) in pending.drain(..) {
                    let schema = schemas.get(&schema_id).cloned();
                    s.channels.entry(id).or_insert_with(|| Arc::new(ChannelInfo { id, topic, message_encoding: enc, schema }));
                }
                match s.channels.get(&channel_id) {
                    Some(ch) => {
                        let ch = ch.clone();
                        let body_loc = match loc {
                            MsgLoc::Chunk { chunk, offset, .. } => {
                                MsgLoc::Chunk { chunk, offset: offset + mcap_records::MESSAGE_HEADER_LEN as u32, len: data.len() as u32 }
                            }
                            MsgLoc::File { offset, .. } => MsgLoc::File { offset: offset + mcap_records::MESSAGE_HEADER_LEN, len: data.len() as u32 },
                        };
                        on_message(&ScannedMessage { channel: &ch, log_time, loc: body_loc, data });
                    }
                    None => *undeclared.entry(channel_id).or_default() += 1,
                }
            }
            _ => {}
        }
        None
    };

    loop {
        if offset + 9 > file_len {
            if !s.complete {
                // No data-end record: the recording was cut off.
                s.problems.push(ScanProblem::Truncated { offset, file_len });
            }
            break;
        }
        read_exact_at(&f, &mut head, offset, path)?;
        let opcode = head[0];
        let len = u64::from_le_bytes(head[1..9].try_into().expect("8 bytes"));
        if len > RECORD_LIMIT || offset + 9 + len > file_len {
            if !s.complete {
                s.problems.push(ScanProblem::Truncated { offset, file_len });
            }
            break;
        }
        if opcode == op::FOOTER {
            break;
        }
        if opcode == op::DATA_END {
            // The summary section follows: it may declare channels that never
            // appeared in the data section (topics without messages).
            s.complete = true;
            in_summary = true;
            offset += 9 + len;
            continue;
        }
        if in_summary && opcode != op::SCHEMA && opcode != op::CHANNEL {
            offset += 9 + len;
            continue;
        }
        body.resize(len as usize, 0);
        read_exact_at(&f, &mut body, offset + 9, path)?;
        if opcode == op::CHUNK {
            let chunk_idx = s.chunks.len() as u32;
            s.chunks.push(ChunkRef { file_offset: offset, record_len: 9 + len });
            match open_chunk(&body, offset) {
                Ok(records_buf) => {
                    let overrun = records(&records_buf, |at, opcode, data| {
                        let loc = MsgLoc::Chunk { chunk: chunk_idx, offset: at as u32, len: data.len() as u32 };
                        if let Some(p) = handle(&mut s, &mut schemas, &mut pending, &mut undeclared, offset, opcode, data, loc) {
                            s.problems.push(p);
                        }
                    });
                    if let Some(at) = overrun {
                        s.problems.push(ScanProblem::BadRecord { offset, why: format!("chunk records overrun at byte {at}") });
                    }
                }
                Err(p) => s.problems.push(p),
            }
        } else {
            let loc = MsgLoc::File { offset: offset + 9, len: len as u32 };
            if let Some(p) = handle(&mut s, &mut schemas, &mut pending, &mut undeclared, offset, opcode, &body, loc) {
                s.problems.push(p);
            }
        }
        offset += 9 + len;
    }
    for (id, schema_id, topic, enc) in pending.drain(..) {
        let schema = schemas.get(&schema_id).cloned();
        s.channels.entry(id).or_insert_with(|| Arc::new(ChannelInfo { id, topic, message_encoding: enc, schema }));
    }
    let mut und: Vec<_> = undeclared.into_iter().collect();
    und.sort();
    for (channel_id, count) in und {
        s.problems.push(ScanProblem::UndeclaredChannel { channel_id, count });
    }
    Ok(s)
}

/// Reads the schema and channel records of a complete file's summary
/// section (located through the footer). Any damage there is ignored: the
/// linear pass still finds the declarations in the data section.
fn preread_summary(f: &File, file_len: u64, schemas: &mut HashMap<u16, Arc<SchemaInfo>>, pending: &mut Vec<(u16, u16, String, String)>) {
    const FOOTER: u64 = 9 + 20 + 8;
    if file_len < 8 + FOOTER {
        return;
    }
    let mut tail = [0u8; FOOTER as usize];
    if f.read_exact_at(&mut tail, file_len - FOOTER).is_err() || &tail[29..] != MAGIC || tail[0] != op::FOOTER {
        return;
    }
    let start = u64::from_le_bytes(tail[9..17].try_into().expect("8 bytes"));
    let end = file_len - FOOTER;
    if start < 8 || start >= end || end - start > RECORD_LIMIT {
        return;
    }
    let mut buf = vec![0u8; (end - start) as usize];
    if f.read_exact_at(&mut buf, start).is_err() {
        return;
    }
    records(&buf, |_, opcode, data| match mcap_records::parse(opcode, data) {
        Ok(Record::Schema { id, name, encoding, data }) => {
            schemas.insert(id, Arc::new(SchemaInfo { name, encoding, data: data.to_vec() }));
        }
        Ok(Record::Channel { id, schema_id, topic, message_encoding }) => pending.push((id, schema_id, topic, message_encoding)),
        _ => {}
    });
}

/// Parses a chunk record body, decompresses it and checks its CRC.
fn open_chunk(body: &[u8], chunk_offset: u64) -> std::result::Result<Vec<u8>, ScanProblem> {
    let rec = mcap_records::parse(op::CHUNK, body).map_err(|why| ScanProblem::BadRecord { offset: chunk_offset, why })?;
    let Record::Chunk(header) = rec else { unreachable!("parsed as a chunk") };
    if !matches!(header.compression.as_str(), "" | "zstd" | "lz4") {
        return Err(ScanProblem::UnsupportedCompression { chunk_offset, compression: header.compression });
    }
    let out = decompress(&header.compression, header.records, header.uncompressed_size)
        .map_err(|e| ScanProblem::BadRecord { offset: chunk_offset, why: format!("decompressing: {e:#}") })?;
    if header.uncompressed_crc != 0 {
        let found = crc32fast::hash(&out);
        if found != header.uncompressed_crc {
            return Err(ScanProblem::BadChunkCrc { chunk_offset, expected: header.uncompressed_crc, found });
        }
    }
    Ok(out)
}

/// Random access to message payloads found by [`scan`], keeping the most
/// recently opened chunks (`capacity`) decompressed.
pub struct ChunkReader {
    path: PathBuf,
    file: File,
    chunks: Vec<ChunkRef>,
    cache: Vec<(u32, Arc<Vec<u8>>)>,
    capacity: usize,
}

impl ChunkReader {
    pub fn open(scan: &Scan, capacity: usize) -> Result<Self> {
        Ok(Self { path: scan.path.clone(), file: open(&scan.path)?, chunks: scan.chunks.clone(), cache: Vec::new(), capacity: capacity.max(1) })
    }

    pub fn fetch(&mut self, loc: MsgLoc) -> Result<Vec<u8>> {
        match loc {
            MsgLoc::File { offset, len } => {
                let mut buf = vec![0u8; len as usize];
                read_exact_at(&self.file, &mut buf, offset, &self.path)?;
                Ok(buf)
            }
            MsgLoc::Chunk { chunk, offset, len } => {
                let data = self.chunk(chunk)?;
                let (a, b) = (offset as usize, offset as usize + len as usize);
                match data.get(a..b) {
                    Some(s) => Ok(s.to_vec()),
                    None => bail!("{}: message at {a}..{b} lies outside chunk {chunk}", self.path.display()),
                }
            }
        }
    }

    fn chunk(&mut self, idx: u32) -> Result<Arc<Vec<u8>>> {
        if let Some(pos) = self.cache.iter().position(|(i, _)| *i == idx) {
            let hit = self.cache.remove(pos);
            let data = hit.1.clone();
            self.cache.push(hit);
            return Ok(data);
        }
        let c = self.chunks.get(idx as usize).with_context(|| format!("{}: no chunk {idx}", self.path.display()))?;
        let mut body = vec![0u8; (c.record_len - 9) as usize];
        read_exact_at(&self.file, &mut body, c.file_offset + 9, &self.path)?;
        let data = Arc::new(open_chunk(&body, c.file_offset).map_err(|p| anyhow::anyhow!("{}: {p}", self.path.display()))?);
        if self.cache.len() >= self.capacity {
            self.cache.remove(0);
        }
        self.cache.push((idx, data.clone()));
        Ok(data)
    }
}
