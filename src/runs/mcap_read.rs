//! Reading MCAP files without holding them in memory.
//!
//! One linear pass over the top-level records ([`scan`], framed by the
//! `mcap` crate's sans-io reader) reads schemas and channels, opens each
//! chunk (checking its CRC), and hands every message to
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
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};

use super::mcap_records::{self, RECORD_HEADER_LEN, Record, op, record_header};

const HEAD: usize = RECORD_HEADER_LEN;
const HEAD64: u64 = HEAD as u64;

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
        let Some(head) = buf.get(pos..pos + HEAD).and_then(|h| <&[u8; HEAD]>::try_from(h).ok()) else {
            return Some(pos);
        };
        let (opcode, len) = record_header(head);
        let start = pos + HEAD;
        if len > (buf.len() - start) as u64 {
            return Some(pos);
        }
        let end = start + len as usize;
        each(start, opcode, &buf[start..end]);
        pos = end;
    }
    None
}

/// Channel records wait here until the next message, so that a schema
/// declared after its channel (in a chunk, say) is still attached.
type PendingChannel = (u16, u16, String, String);

/// The state of one linear pass: what has been declared so far, and the
/// scan being filled in.
struct Scanner {
    s: Scan,
    schemas: HashMap<u16, Arc<SchemaInfo>>,
    pending: Vec<PendingChannel>,
    undeclared: HashMap<u16, usize>,
}

impl Scanner {
    fn declare_pending(&mut self) {
        for (id, schema_id, topic, enc) in self.pending.drain(..) {
            let schema = self.schemas.get(&schema_id).cloned();
            self.s.channels.entry(id).or_insert_with(|| Arc::new(ChannelInfo { id, topic, message_encoding: enc, schema }));
        }
    }

    /// One record, at the top level or inside a chunk (schema and channel
    /// records may come in either). `record_at` is the file offset a problem names.
    fn handle(&mut self, record_at: u64, opcode: u8, data: &[u8], loc: MsgLoc, on_message: &mut impl FnMut(&ScannedMessage)) {
        let rec = match mcap_records::parse(opcode, data) {
            Ok(r) => r,
            Err(why) => return self.s.problems.push(ScanProblem::BadRecord { offset: record_at, why }),
        };
        match rec {
            Record::Header { profile, library } => {
                self.s.profile = profile;
                self.s.library = library;
            }
            Record::Schema { id, name, encoding, data } => {
                self.schemas.insert(id, Arc::new(SchemaInfo { name, encoding, data: data.to_vec() }));
            }
            Record::Channel { id, schema_id, topic, message_encoding } => self.pending.push((id, schema_id, topic, message_encoding)),
            Record::Metadata { name, metadata } => self.s.metadata.push((name, metadata)),
            Record::Message { channel_id, log_time, data } => {
                self.declare_pending();
                let Some(ch) = self.s.channels.get(&channel_id).cloned() else {
                    *self.undeclared.entry(channel_id).or_default() += 1;
                    return;
                };
                let header = mcap_records::MESSAGE_HEADER_LEN;
                let body_loc = match loc {
                    MsgLoc::Chunk { chunk, offset, .. } => MsgLoc::Chunk { chunk, offset: offset + header as u32, len: data.len() as u32 },
                    MsgLoc::File { offset, .. } => MsgLoc::File { offset: offset + header, len: data.len() as u32 },
                };
                on_message(&ScannedMessage { channel: &ch, log_time, loc: body_loc, data });
            }
            _ => {}
        }
    }

    /// A chunk record's body: decompressed, CRC-checked, its records handled.
    fn chunk(&mut self, offset: u64, body: &[u8], on_message: &mut impl FnMut(&ScannedMessage)) {
        let chunk_idx = self.s.chunks.len() as u32;
        self.s.chunks.push(ChunkRef { file_offset: offset, record_len: HEAD64 + body.len() as u64 });
        match open_chunk(body, offset) {
            Ok(records_buf) => {
                let overrun = records(&records_buf, |at, opcode, data| {
                    let loc = MsgLoc::Chunk { chunk: chunk_idx, offset: at as u32, len: data.len() as u32 };
                    self.handle(offset, opcode, data, loc, on_message);
                });
                if let Some(at) = overrun {
                    self.s.problems.push(ScanProblem::BadRecord { offset, why: format!("chunk records overrun at byte {at}") });
                }
            }
            Err(p) => self.s.problems.push(p),
        }
    }

    /// The top-level records to the footer, a cut, or a length that
    /// overruns the file. The `mcap` crate's sans-io reader frames them
    /// (chunks whole: drive opens them itself, to go on past a damaged one
    /// and to note where each message lies); drive feeds it the file and
    /// counts offsets, never giving it more bytes than remain, so no length
    /// field makes it reserve more than the file holds.
    fn top_level(&mut self, f: &File, path: &Path, on_message: &mut impl FnMut(&ScannedMessage)) -> Result<()> {
        let file_len = self.s.file_len;
        let options = LinearReaderOptions::default()
            .with_emit_chunks(true)
            .with_skip_end_magic(true)
            .with_record_length_limit(file_len.min(RECORD_LIMIT) as usize);
        let mut reader = LinearReader::new_with_options(options);
        let mut fed = 0u64;
        // Where the next top-level record starts: after the magic, then record by record.
        let mut offset = MAGIC.len() as u64;
        let mut in_summary = false;
        loop {
            let event = match reader.next_event() {
                None => break,
                Some(Err(_)) => break,
                Some(Ok(e)) => e,
            };
            let (opcode, body) = match event {
                LinearReadEvent::ReadRequest(n) => {
                    let n = (n as u64).min(file_len - fed) as usize;
                    read_exact_at(f, reader.insert(n), fed, path)?;
                    reader.notify_read(n);
                    fed += n as u64;
                    continue;
                }
                LinearReadEvent::Record { opcode, data } => (opcode, data),
            };
            if opcode == op::FOOTER {
                return Ok(());
            }
            if opcode == op::DATA_END {
                // The summary section follows: it may declare channels that never
                // appeared in the data section (topics without messages).
                self.s.complete = true;
                in_summary = true;
            } else if opcode == op::CHUNK {
                if !in_summary {
                    self.chunk(offset, body, on_message);
                }
            } else if !in_summary || opcode == op::SCHEMA || opcode == op::CHANNEL {
                let loc = MsgLoc::File { offset: offset + HEAD64, len: body.len() as u32 };
                self.handle(offset, opcode, body, loc, on_message);
            }
            offset += HEAD64 + body.len() as u64;
        }
        if !self.s.complete {
            // No data-end record: the recording was cut off, or a length ran past its end.
            self.s.problems.push(ScanProblem::Truncated { offset, file_len });
        }
        Ok(())
    }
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
    let s = Scan {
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
    let mut sc = Scanner { s, schemas: HashMap::new(), pending: Vec::new(), undeclared: HashMap::new() };
    // Channels declared in the summary are known up front, so a damaged
    // chunk that held their first declaration costs only its own messages.
    preread_summary(&f, file_len, &mut sc.schemas, &mut sc.pending);
    sc.top_level(&f, path, &mut on_message)?;
    sc.declare_pending();
    let mut und: Vec<_> = sc.undeclared.into_iter().collect();
    und.sort();
    for (channel_id, count) in und {
        sc.s.problems.push(ScanProblem::UndeclaredChannel { channel_id, count });
    }
    Ok(sc.s)
}

/// Reads the schema and channel records of a complete file's summary
/// section (located through the footer). Any damage there is ignored: the
/// linear pass still finds the declarations in the data section.
fn preread_summary(f: &File, file_len: u64, schemas: &mut HashMap<u16, Arc<SchemaInfo>>, pending: &mut Vec<PendingChannel>) {
    // The footer record (summary start, summary offset start, CRC), then the closing magic.
    const FOOTER: u64 = HEAD64 + 20 + 8;
    if file_len < 8 + FOOTER {
        return;
    }
    let mut tail = [0u8; FOOTER as usize];
    if f.read_exact_at(&mut tail, file_len - FOOTER).is_err() || &tail[HEAD + 20..] != MAGIC {
        return;
    }
    if record_header(tail[..HEAD].try_into().expect("9 bytes")).0 != op::FOOTER {
        return;
    }
    let start = u64::from_le_bytes(tail[HEAD..HEAD + 8].try_into().expect("8 bytes"));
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
        let mut body = vec![0u8; (c.record_len - HEAD64) as usize];
        read_exact_at(&self.file, &mut body, c.file_offset + HEAD64, &self.path)?;
        let data = Arc::new(open_chunk(&body, c.file_offset).map_err(|p| anyhow::anyhow!("{}: {p}", self.path.display()))?);
        if self.cache.len() >= self.capacity {
            self.cache.remove(0);
        }
        self.cache.push((idx, data.clone()));
        Ok(data)
    }
}
