//! Damaged recordings, made on purpose: every top-level record cut off,
//! lengths set to absurd values, chunk headers lying about their size, CDR
//! length fields inside real payloads blown up, and random bit flips, over
//! the real files in `../shared/data` and the fixtures. Reading them must
//! never panic, never make one allocation much larger than the file (a
//! damaged length must not turn into a multi-gigabyte `Vec`), and the
//! structural damage must be reported, not silently read as a shorter run.
//!
//! One test, so the allocation counter sees only this work.

use std::alloc::{GlobalAlloc, Layout, System};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use drive::runs::config::DataConfig;
use drive::runs::decode::{self, Decoder};
use drive::runs::inspect;
use drive::runs::mcap_read;
use drive::topics::TopicMap;

/// Records the largest single allocation since the last reset.
struct Tracking;

static LARGEST: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Tracking {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LARGEST.fetch_max(new_size, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOC: Tracking = Tracking;

/// No single buffer may exceed this while reading a damaged input of
/// `len` bytes: a few copies of the file, or 64 MiB for small files
/// (decoded camera frames and chunk buffers are legitimately that big).
fn allocation_bound(len: usize) -> usize {
    (4 * len).max(64 << 20)
}

/// Deterministic, so a failure names a mutant that can be rebuilt.
struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

/// A top-level record: where it starts, its opcode, and its body's range.
struct Rec {
    at: usize,
    opcode: u8,
    body: std::ops::Range<usize>,
}

fn top_level_records(bytes: &[u8]) -> Vec<Rec> {
    let mut out = Vec::new();
    let mut pos = 8;
    while pos + 9 <= bytes.len() {
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        if pos + 9 + len > bytes.len() {
            break;
        }
        out.push(Rec { at: pos, opcode: bytes[pos], body: pos + 9..pos + 9 + len });
        pos += 9 + len;
    }
    out
}

const CHUNK: u8 = 0x06;
const DATA_END: u8 = 0x0F;
const FOOTER: u8 = 0x02;

/// How one damaged file was read.
enum Outcome {
    Panicked(String),
    /// An error (the message) or a report: problems, and whether the data section ended properly.
    Read { error: Option<String>, problems: Vec<String>, complete: bool, messages: usize },
}

struct Fuzz {
    dir: tempfile::TempDir,
    checked: usize,
    failures: Vec<String>,
}

impl Fuzz {
    /// Writes `bytes`, scans it (and, when asked, runs the whole `inspect`
    /// on it, which also decodes payloads and builds the training index).
    fn read(&mut self, bytes: &[u8], with_inspect: bool) -> (Outcome, usize) {
        let path = self.dir.path().join("mutant.mcap");
        std::fs::write(&path, bytes).unwrap();
        self.checked += 1;
        LARGEST.store(0, Ordering::Relaxed);
        let result = catch_unwind(AssertUnwindSafe(|| {
            let mut messages = 0usize;
            let scanned = mcap_read::scan(&path, |m| {
                messages += 1;
                if let Ok(d) = decode::decoder_for(m.channel) {
                    poke_decoder(d, m.data);
                }
            });
            let mut outcome = match scanned {
                Ok(s) => Outcome::Read { error: None, problems: s.problems.iter().map(|p| p.to_string()).collect(), complete: s.complete, messages },
                Err(e) => Outcome::Read { error: Some(format!("{e:#}")), problems: vec![], complete: false, messages },
            };
            if with_inspect {
                // inspect must agree: an error, or a report (its problems are not
                // checked here beyond existing: scan's are).
                if let Err(e) = inspect::inspect(&path, &TopicMap::default(), &DataConfig::default())
                    && let Outcome::Read { error: None, .. } = outcome
                {
                    outcome = Outcome::Read { error: Some(format!("inspect: {e:#}")), problems: vec![], complete: false, messages };
                }
            }
            outcome
        }));
        let largest = LARGEST.load(Ordering::Relaxed);
        let outcome = result.unwrap_or_else(|p| {
            Outcome::Panicked(p.downcast_ref::<String>().cloned().or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string())).unwrap_or_default())
        });
        (outcome, largest)
    }

    /// Reads a mutant and checks the rules; `must_report` for damage a
    /// user has to hear about.
    fn check(&mut self, what: &str, bytes: &[u8], with_inspect: bool, must_report: bool) {
        let (outcome, largest) = self.read(bytes, with_inspect);
        let bound = allocation_bound(bytes.len());
        if largest > bound {
            self.failures.push(format!("{what}: one allocation of {largest} bytes for a {}-byte file", bytes.len()));
        }
        match outcome {
            Outcome::Panicked(msg) => self.failures.push(format!("{what}: panicked: {msg}")),
            Outcome::Read { error: Some(e), .. } => {
                if !e.contains("mutant.mcap") {
                    self.failures.push(format!("{what}: error does not name the file: {e}"));
                }
            }
            Outcome::Read { error: None, problems, complete, messages } => {
                if must_report && problems.is_empty() && complete {
                    self.failures.push(format!("{what}: read as a complete file with no problems ({messages} messages)"));
                }
                for p in &problems {
                    if !(p.contains("byte") || p.contains("channel")) {
                        self.failures.push(format!("{what}: problem names no place in the file: {p}"));
                    }
                }
            }
        }
    }
}

/// Runs the payload decoders that apply; errors are fine, panics are not.
fn poke_decoder(d: Decoder, payload: &[u8]) {
    if d.is_image() {
        let _ = decode::image(d, payload);
    } else {
        for field in ["data", "drive.steering_angle", "drive.speed", "angular_velocity.z", "linear_acceleration.x", "x"] {
            let _ = decode::scalar(d, field, payload);
        }
    }
}

fn real(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/real").join(name)
}

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data-fixtures").join(name)
}

/// Structural mutants of one file: cuts at and inside every top-level
/// record (the summary section's records are optional, so a cut after
/// data-end need not be reported), absurd record lengths, chunks that
/// lie about their uncompressed size or record length.
fn structural(f: &mut Fuzz, name: &str, bytes: &[u8], budget: usize, with_inspect: bool) {
    let recs = top_level_records(bytes);
    assert!(!recs.is_empty(), "{name}: the test's record walk found nothing");
    let data_end = recs.iter().find(|r| r.opcode == DATA_END).map(|r| r.at).unwrap_or(bytes.len());
    // Cuts: sample evenly when the file has more records than the budget.
    let step = recs.len().div_ceil(budget).max(1);
    for r in recs.iter().step_by(step) {
        if r.opcode == FOOTER {
            continue;
        }
        let in_data = r.at < data_end;
        for cut in [r.at + 4, r.body.start + r.body.len() / 2] {
            if cut < bytes.len() {
                f.check(&format!("{name} cut at byte {cut} (record 0x{:02x} at {})", r.opcode, r.at), &bytes[..cut], with_inspect, in_data);
            }
        }
        for huge in [u64::MAX, 1 << 40, (bytes.len() - r.at) as u64] {
            let mut m = bytes.to_vec();
            m[r.at + 1..r.at + 9].copy_from_slice(&huge.to_le_bytes());
            f.check(&format!("{name} record 0x{:02x} at {} length set to {huge}", r.opcode, r.at), &m, with_inspect, in_data);
        }
    }
    // Chunks: body = start u64, end u64, uncompressed_size u64, crc u32,
    // compression (u32 length + bytes), records (u64 length + bytes).
    for r in recs.iter().filter(|r| r.opcode == CHUNK).step_by(step) {
        let b = r.body.start;
        for huge in [u64::MAX, 1 << 40, 1 << 30] {
            let mut m = bytes.to_vec();
            m[b + 16..b + 24].copy_from_slice(&huge.to_le_bytes());
            f.check(&format!("{name} chunk at {} uncompressed size set to {huge}", r.at), &m, with_inspect, true);
        }
        let clen = u32::from_le_bytes(bytes[b + 28..b + 32].try_into().unwrap()) as usize;
        let rl = b + 32 + clen;
        for huge in [u64::MAX, 1 << 40] {
            let mut m = bytes.to_vec();
            m[rl..rl + 8].copy_from_slice(&huge.to_le_bytes());
            f.check(&format!("{name} chunk at {} records length set to {huge}", r.at), &m, with_inspect, true);
        }
        let mut m = bytes.to_vec();
        m[b + 28..b + 32].copy_from_slice(&u32::MAX.to_le_bytes());
        f.check(&format!("{name} chunk at {} compression name length set to 2^32-1", r.at), &m, with_inspect, true);
    }
}

/// Random flips of 1-3 bits anywhere: only no panic and no huge allocation.
fn flips(f: &mut Fuzz, name: &str, bytes: &[u8], count: usize, rng: &mut SplitMix, with_inspect: bool) {
    for _ in 0..count {
        let mut m = bytes.to_vec();
        let mut at = Vec::new();
        for _ in 0..1 + rng.below(3) {
            let i = rng.below(m.len());
            m[i] ^= 1 << rng.below(8);
            at.push(i);
        }
        f.check(&format!("{name} bits flipped at {at:?}"), &m, with_inspect, false);
    }
}

/// Every aligned u32 of a real payload set to absurd lengths, decoded in memory.
fn payload_lengths(f: &mut Fuzz, name: &str, path: &Path, per_channel: usize) {
    let mut samples: Vec<(Decoder, Vec<u8>)> = Vec::new();
    let mut seen: std::collections::HashMap<u16, usize> = Default::default();
    mcap_read::scan(path, |m| {
        let n = seen.entry(m.channel.id).or_default();
        if *n < per_channel
            && let Ok(d) = decode::decoder_for(m.channel)
        {
            *n += 1;
            samples.push((d, m.data.to_vec()));
        }
    })
    .unwrap();
    for (d, payload) in samples {
        for at in (4..payload.len().saturating_sub(3)).step_by(4).take(64) {
            for huge in [u32::MAX, 0x7FFF_FFFF, 0x0100_0000] {
                let mut m = payload.clone();
                m[at..at + 4].copy_from_slice(&huge.to_le_bytes());
                LARGEST.store(0, Ordering::Relaxed);
                f.checked += 1;
                let r = catch_unwind(AssertUnwindSafe(|| poke_decoder(d, &m)));
                let largest = LARGEST.load(Ordering::Relaxed);
                if r.is_err() {
                    f.failures.push(format!("{name}: {d:?} payload with u32 at {at} set to {huge:#x} panicked"));
                }
                if largest > allocation_bound(m.len()) {
                    f.failures.push(format!("{name}: {d:?} payload with u32 at {at} set to {huge:#x} allocated {largest} bytes"));
                }
            }
        }
    }
}

/// Image headers claiming enormous sizes: JPEG SOF and PNG IHDR dimensions.
fn image_headers(f: &mut Fuzz) {
    let img = image::RgbImage::from_fn(64, 48, |x, y| image::Rgb([x as u8, y as u8, 7]));
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 80).encode_image(&img).unwrap();
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png).write_image(img.as_raw(), 64, 48, image::ExtendedColorType::Rgb8).unwrap();
    let sof = jpeg.windows(2).position(|w| w == [0xFF, 0xC0]).expect("baseline JPEG has SOF0");
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("jpeg 65535x65535", patch(&jpeg, sof + 5, &[0xFF, 0xFF, 0xFF, 0xFF]), "jpeg"),
        ("jpeg 0x0", patch(&jpeg, sof + 5, &[0, 0, 0, 0]), "jpeg"),
        ("png 2^31x2^31", patch(&png, 16, &[0x7F, 0xFF, 0xFF, 0xFF, 0x7F, 0xFF, 0xFF, 0xFF]), "png"),
        ("png 100000x100000", patch(&png, 16, &100_000u32.to_be_bytes().repeat(2)), "png"),
    ];
    for (what, data, format) in cases {
        LARGEST.store(0, Ordering::Relaxed);
        f.checked += 1;
        match catch_unwind(AssertUnwindSafe(|| decode::compressed(&data, format))) {
            Err(_) => f.failures.push(format!("{what}: panicked")),
            Ok(Ok(i)) => f.failures.push(format!("{what}: decoded as {}x{}", i.width(), i.height())),
            Ok(Err(_)) => {}
        }
        let largest = LARGEST.load(Ordering::Relaxed);
        if largest > 64 << 20 {
            f.failures.push(format!("{what}: allocated {largest} bytes"));
        }
    }
}

fn patch(bytes: &[u8], at: usize, with: &[u8]) -> Vec<u8> {
    let mut m = bytes.to_vec();
    m[at..at + with.len()].copy_from_slice(with);
    m
}

use image::ImageEncoder;

#[test]
fn damaged_recordings_are_reported_without_panics_or_huge_allocations() {
    let mut f = Fuzz { dir: tempfile::tempdir().unwrap(), checked: 0, failures: Vec::new() };
    let mut rng = SplitMix(0x5EED);
    // Small real files: every record, and inspect on each mutant.
    let small = [
        real("rosbag2_talker.mcap"),
        real("rosbag2_cdr_test.mcap"),
        real("foxglove_log_protobuf.mcap"),
        real("rosbag2_wbag_split/wbag_0.mcap"),
    ];
    for p in &small {
        let bytes = std::fs::read(p).unwrap();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        structural(&mut f, &name, &bytes, 200, true);
        flips(&mut f, &name, &bytes, 150, &mut rng, true);
        payload_lengths(&mut f, &name, p, 2);
    }
    // Larger files (camera frames, chunked, compressed): sampled records, scan only.
    for p in [real("rosbag2_humble_sensors.mcap"), fixture("run-000-day-ccw.mcap")] {
        let bytes = std::fs::read(&p).unwrap();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        structural(&mut f, &name, &bytes, 12, false);
        flips(&mut f, &name, &bytes, 12, &mut rng, false);
        payload_lengths(&mut f, &name, &p, 1);
    }
    image_headers(&mut f);
    eprintln!("{} damaged inputs read", f.checked);
    assert!(f.checked > 1000, "too few mutants ({}) to mean anything", f.checked);
    assert!(f.failures.is_empty(), "{} of {} damaged inputs were mishandled:\n{}", f.failures.len(), f.checked, f.failures.join("\n"));
}
