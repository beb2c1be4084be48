//! Bad input never panics and never destroys data: each case below is a
//! recording broken in one way, and each must give a clear report or error.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use drive::runs::config::DataConfig;
use drive::runs::dataset::Dataset;
use drive::runs::index::RunIndex;
use drive::runs::loader::Loader;
use drive::runs::mcap_read::{self, ScanProblem};
use drive::ros::msgs::Imu;
use drive::sim::SynthOptions;
use drive::sim::record::{RunWriter, TickMessages};
use drive::sim::synth::{StereoRenderer, simulate};
use drive::topics::TopicMap;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data-fixtures").join(name)
}

struct Tick {
    stamp_ns: u64,
    left: Vec<u8>,
    right: Vec<u8>,
    steering: f32,
    motor: f32,
    mode: u8,
}

/// A 6 s synth run as ticks, to be broken by the test before writing.
fn ticks() -> Vec<Tick> {
    let spec = SynthOptions { seconds: 6.0, ..SynthOptions::default() }.run(0);
    let scene = spec.scene();
    let sim = simulate(&spec, &scene);
    let r = StereoRenderer::new(spec.rig);
    sim.iter()
        .enumerate()
        .map(|(k, t)| {
            let [left, right] = r.render_jpeg(&scene, &t.car, t.t, k as u64, 80);
            Tick { stamp_ns: 1_000_000_000 + k as u64 * 33_333_333, left, right, steering: t.steering, motor: t.motor, mode: t.mode }
        })
        .collect()
}

fn write(path: &Path, ticks: &[Tick]) {
    let mut w = RunWriter::create(path, &TopicMap::default(), Default::default()).unwrap();
    for t in ticks {
        w.write_tick(&TickMessages {
            stamp_ns: t.stamp_ns,
            left_jpeg: &t.left,
            right_jpeg: &t.right,
            steering: t.steering,
            motor: t.motor,
            mode: t.mode,
            imu: Imu::default(),
            wheel_speed: 1.0,
            intervened: false,
        })
        .unwrap();
    }
    w.finish().unwrap();
}

fn index(path: &Path) -> RunIndex {
    RunIndex::build(path, &TopicMap::default(), &DataConfig::default()).unwrap()
}

#[test]
fn truncated_file_yields_every_complete_message_then_warns() {
    let path = fixture("broken/run-000-day-ccw.truncated.mcap");
    let before = std::fs::read(&path).unwrap();
    let mut n = 0;
    let scan = mcap_read::scan(&path, |_| n += 1).unwrap();
    // The Python stream reader of the mcap project counts the same 582 (data-fixtures/README.md).
    assert_eq!(n, 582);
    assert!(matches!(scan.problems.as_slice(), [ScanProblem::Truncated { .. }]), "{:?}", scan.problems);
    let run = index(&path);
    assert!(run.warnings.iter().any(|w| w.contains("truncated")), "{:?}", run.warnings);
    assert_eq!(run.frames.len(), 582 / 7);
    assert_eq!(std::fs::read(&path).unwrap(), before, "input file changed");
}

#[test]
fn corrupted_chunk_crc_skips_that_chunk_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let mut bytes = std::fs::read(fixture("run-000-day-ccw.mcap")).unwrap();
    // The second chunk record (the first holds only schema and channel
    // records, which the summary repeats): walk the top-level records.
    let mut pos = 8;
    let mut chunks = 0;
    loop {
        let op = bytes[pos];
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        chunks += (op == 0x06) as usize;
        if op == 0x06 && chunks == 2 {
            // Chunk body: start u64, end u64, uncompressed size u64, uncompressed CRC u32.
            bytes[pos + 9 + 24] ^= 0xff;
            break;
        }
        pos += 9 + len;
    }
    let path = dir.path().join("crc.mcap");
    std::fs::write(&path, &bytes).unwrap();
    let scan = mcap_read::scan(&path, |_| {}).unwrap();
    assert!(scan.problems.iter().any(|p| matches!(p, ScanProblem::BadChunkCrc { .. })), "{:?}", scan.problems);
    let text = scan.problems.iter().map(|p| p.to_string()).collect::<Vec<_>>().join("; ");
    assert!(text.contains("CRC mismatch"), "{text}");
    let run = index(&path);
    assert!(run.frames.len() < 180 && !run.frames.is_empty(), "{} frames", run.frames.len());
}

#[test]
fn message_on_an_undeclared_channel_is_skipped_and_reported() {
    // A minimal hand-written MCAP: magic, header, one message on channel 7
    // (never declared), data end, footer, magic.
    let mut b = b"\x89MCAP0\r\n".to_vec();
    let rec = |b: &mut Vec<u8>, op: u8, body: &[u8]| {
        b.push(op);
        b.extend_from_slice(&(body.len() as u64).to_le_bytes());
        b.extend_from_slice(body);
    };
    let mut header = Vec::new();
    for s in ["ros2", "hand"] {
        header.extend_from_slice(&(s.len() as u32).to_le_bytes());
        header.extend_from_slice(s.as_bytes());
    }
    rec(&mut b, 0x01, &header);
    let mut msg = Vec::new();
    msg.extend_from_slice(&7u16.to_le_bytes());
    msg.extend_from_slice(&1u32.to_le_bytes());
    msg.extend_from_slice(&5u64.to_le_bytes());
    msg.extend_from_slice(&5u64.to_le_bytes());
    msg.extend_from_slice(&[0, 1, 0, 0, 1, 2, 3, 4]);
    rec(&mut b, 0x05, &msg);
    rec(&mut b, 0x0f, &0u32.to_le_bytes());
    rec(&mut b, 0x02, &[0u8; 20]);
    b.extend_from_slice(b"\x89MCAP0\r\n");
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("undeclared.mcap");
    std::fs::write(&path, &b).unwrap();
    let mut n = 0;
    let scan = mcap_read::scan(&path, |_| n += 1).unwrap();
    assert_eq!(n, 0);
    assert_eq!(scan.problems, vec![ScanProblem::UndeclaredChannel { channel_id: 7, count: 1 }]);
    assert!(scan.complete);
    let e = format!("{:#}", RunIndex::build(&path, &TopicMap::default(), &DataConfig::default()).err().unwrap());
    assert!(e.contains("no left camera topic"), "{e}");
}

#[test]
fn not_an_mcap_file_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("notes.mcap");
    std::fs::write(&path, b"hello").unwrap();
    let e = format!("{:#}", mcap_read::scan(&path, |_| {}).err().unwrap());
    assert!(e.contains("notes.mcap") && e.contains("not an MCAP file"), "{e}");
}

#[test]
fn missing_right_camera_names_the_topic() {
    let mut map = TopicMap::default();
    map.right.topic = "/camera/right/missing".into();
    let e = format!("{:#}", RunIndex::build(&fixture("run-000-day-ccw.mcap"), &map, &DataConfig::default()).err().unwrap());
    assert!(e.contains("right camera") && e.contains("/camera/right/missing") && e.contains("/camera/left/image_raw/compressed"), "{e}");
    // A file whose right camera stops half-way: frames without a partner are dropped and counted.
    let dir = tempfile::tempdir().unwrap();
    let t = ticks();
    let path = dir.path().join("half.mcap");
    let mut w = RunWriter::create(&path, &TopicMap::default(), Default::default()).unwrap();
    for (k, tick) in t.iter().enumerate() {
        w.write_image(0, tick.stamp_ns, &tick.left).unwrap();
        if k < 120 {
            w.write_image(1, tick.stamp_ns, &tick.right).unwrap();
        }
        w.write_controls(tick.stamp_ns, tick.steering, tick.motor, tick.mode, &Imu::default(), 1.0).unwrap();
    }
    w.finish().unwrap();
    let run = index(&path);
    assert_eq!((run.report.left_frames, run.report.right_frames), (180, 120));
    assert_eq!(run.report.no_stereo_partner, 60);
    assert_eq!(run.frames.len(), 120);
}

#[test]
fn corrupt_jpeg_in_one_frame_skips_only_the_windows_that_use_it() {
    let dir = tempfile::tempdir().unwrap();
    let mut t = ticks();
    t[100].left = vec![0xff, 0xd8, 0xff, 0xe0, 1, 2, 3, 4, 5, 6, 7, 8]; // a JPEG header, then garbage
    let path = dir.path().join("corrupt.mcap");
    write(&path, &t);
    let cfg = DataConfig { flip: false, ..DataConfig::default() };
    let ds = Arc::new(Dataset::open(std::slice::from_ref(&path), &TopicMap::default(), &cfg).unwrap());
    let loader = Loader::new(ds.clone());
    let all = ds.samples_of(&[0]);
    let batch = loader.batch(&all);
    // Windows ending at t use frames t-15, t-12, ..., t: those with 100 among them fail.
    let bad: Vec<u32> = all.iter().map(|s| s.end).filter(|&e| (0..6).any(|i| e as i64 - 3 * i == 100)).collect();
    assert_eq!(batch.skipped.len(), bad.len());
    assert_eq!(batch.len(), all.len() - bad.len());
    let (s, why) = &batch.skipped[0];
    assert!(bad.contains(&s.end));
    assert!(why.contains("corrupt.mcap") && why.contains("left camera frame 100"), "{why}");
}

#[test]
fn nan_and_out_of_range_controls_are_rejected_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let mut t = ticks();
    t[90].steering = f32::NAN;
    t[120].motor = 150.0;
    let path = dir.path().join("nan.mcap");
    write(&path, &t);
    let run = index(&path);
    assert_eq!(run.report.bad_control, 2);
    // The two bad frames cut the drive into pieces, each too short for a segment (> 110 frames).
    assert!(run.segments.is_empty(), "{:?}", run.segments);
    assert!(run.report.short_segment_frames > 0);
    assert!(run.frames.iter().all(|f| f.steering.is_finite() && (0.0..=1.0).contains(&f.motor)));
}

#[test]
fn timestamps_going_backwards_are_reported_and_sorted() {
    let dir = tempfile::tempdir().unwrap();
    let mut t = ticks();
    t.swap(60, 61);
    let path = dir.path().join("backwards.mcap");
    write(&path, &t);
    let run = index(&path);
    assert_eq!(run.report.backwards_timestamps, 1);
    assert!(run.frames.windows(2).all(|w| w[0].t_ns < w[1].t_ns));
    assert_eq!(run.frames.len(), 180);
}

#[test]
fn a_stereo_partner_farther_than_half_a_period_is_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let t = ticks();
    let path = dir.path().join("offset.mcap");
    // The right camera runs 10 ms late, and from frame 150 on at half the
    // rate: odd left frames then have no right frame within half a period.
    let mut w = RunWriter::create(&path, &TopicMap::default(), Default::default()).unwrap();
    for (k, tick) in t.iter().enumerate() {
        w.write_image(0, tick.stamp_ns, &tick.left).unwrap();
        if k < 150 || k % 2 == 0 {
            w.write_image(1, tick.stamp_ns + 10_000_000, &tick.right).unwrap();
        }
        w.write_controls(tick.stamp_ns, tick.steering, tick.motor, tick.mode, &Imu::default(), 1.0).unwrap();
    }
    w.finish().unwrap();
    let run = index(&path);
    assert_eq!(run.report.no_stereo_partner, 15);
    assert_eq!(run.frames.len(), 165);
}
