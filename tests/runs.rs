//! Recorded runs -> windows, against drive's own fixtures and the real
//! MCAP files of other tools in ../shared/data.

use std::path::{Path, PathBuf};

use drive::runs::config::DataConfig;
use drive::runs::index::RunIndex;
use drive::topics::TopicMap;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data-fixtures").join(name)
}

#[test]
fn synth_fixture_indexes_as_expected() {
    let run = RunIndex::build(&fixture("run-000-day-ccw.mcap"), &TopicMap::default(), &DataConfig::default()).unwrap();
    let r = &run.report;
    assert_eq!((r.left_frames, r.right_frames), (180, 180));
    assert_eq!(run.frames.len(), 180);
    // 1 s idle at the start (mode 0), then 150 frames of driving: one segment.
    assert_eq!(r.not_driving, 30);
    assert_eq!(run.segments.len(), 1);
    assert_eq!((run.segments[0].start, run.segments[0].end), (30, 179));
    // Windows need 15 frames before and 33 after their newest frame.
    assert_eq!(run.windows.len(), 150 - 15 - 33);
    assert_eq!(run.windows[0], 45);
    assert_eq!(*run.windows.last().unwrap(), 179 - 33);
    assert!((run.period_s - 1.0 / 30.0).abs() < 1e-6);
    assert!(run.warnings.is_empty(), "{:?}", run.warnings);
}

use std::sync::Arc;

use drive::runs::dataset::{Dataset, Sample};
use drive::runs::decode::{self, Decoder};
use drive::runs::loader::Loader;
use drive::runs::mcap_read::{self, ScanProblem};
#[allow(unused)]
fn _p(_: ScanProblem) {}

fn real(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/real").join(name)
}

/// Every message of a file as (topic, schema, log_time, payload).
fn messages(path: &Path) -> Vec<(String, String, u64, Vec<u8>)> {
    let mut out = Vec::new();
    mcap_read::scan(path, |m| out.push((m.channel.topic.clone(), m.channel.schema_name().to_string(), m.log_time, m.data.to_vec())))
        .unwrap();
    out
}

#[test]
fn real_rosbag2_lists_32_channels_and_decodes_both_images() {
    let path = real("rosbag2_humble_sensors.mcap");
    let mut payloads = Vec::new();
    let scan = mcap_read::scan(&path, |m| {
        if m.channel.topic == "/compressed_image" || m.channel.topic == "/image" {
            payloads.push((m.channel.topic.clone(), m.data.to_vec()));
        }
    })
    .unwrap();
    assert_eq!(scan.channels.len(), 32);
    assert_eq!(scan.profile, "ros2");
    assert!(scan.complete && scan.problems.is_empty(), "{:?}", scan.problems);
    assert_eq!(payloads.len(), 2);

    let (_, jpeg_msg) = payloads.iter().find(|(t, _)| t == "/compressed_image").unwrap();
    let (img, info) = decode::image(Decoder::CompressedImage, jpeg_msg).unwrap();
    assert_eq!(info.bytes, 361_069);
    assert!(info.format.contains("jpeg"), "{}", info.format);
    // Independent extraction: the JPEG starts at the first SOI marker of the
    // payload (CDR pads the message's end, so it is not simply the tail);
    // decode it with the image crate directly and compare every pixel.
    let soi = jpeg_msg.windows(3).position(|w| w == [0xff, 0xd8, 0xff]).unwrap();
    let raw = &jpeg_msg[soi..soi + 361_069];
    assert_eq!(&raw[raw.len() - 2..], &[0xff, 0xd9], "JPEG does not end with EOI");
    let independent = image::load_from_memory_with_format(raw, image::ImageFormat::Jpeg).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), independent.dimensions());
    assert!(img.as_raw() == independent.as_raw(), "pixels differ from an independent decode");

    let (_, raw_msg) = payloads.iter().find(|(t, _)| t == "/image").unwrap();
    let (img, info) = decode::image(Decoder::RawImage, raw_msg).unwrap();
    assert_eq!(img.dimensions(), (640, 480));
    assert!(info.format.contains("rgb8") && info.format.contains("step 1920"), "{}", info.format);
    // Laid out by hand: encapsulation 4, stamp 8, frame_id "base_link" 4+10,
    // pad 2, height 4, width 4, encoding "rgb8" 4+5, is_bigendian 1, pad 2,
    // step 4, data length 4: pixels from byte 56, 640 * 480 * 3 of them.
    assert_eq!(u32::from_le_bytes(raw_msg[28..32].try_into().unwrap()), 480);
    assert_eq!(u32::from_le_bytes(raw_msg[48..52].try_into().unwrap()), 1920);
    assert_eq!(u32::from_le_bytes(raw_msg[52..56].try_into().unwrap()), 640 * 480 * 3);
    let data = &raw_msg[56..56 + 640 * 480 * 3];
    assert!(img.as_raw().as_slice() == data, "raw rgb8 pixels differ");
}

#[test]
fn a_topic_map_can_point_both_cameras_at_real_topics() {
    let mut map = TopicMap::default();
    map.left.topic = "/compressed_image".into();
    map.right.topic = "/image".into();
    map.steering.topic = "/imu".into();
    map.steering.field = "angular_velocity.z".into();
    map.motor = map.steering.clone();
    map.state = None;
    // /imu is a sensor_msgs/msg/Imu: readable as a number through a field path.
    let run = RunIndex::build(&real("rosbag2_humble_sensors.mcap"), &map, &DataConfig::default()).unwrap();
    assert_eq!((run.report.left_frames, run.report.right_frames), (1, 1));
    assert_eq!(run.windows.len(), 0);
}

#[test]
fn files_without_cameras_or_with_other_encodings_are_clear_errors() {
    let map = TopicMap::default();
    let cfg = DataConfig::default();
    let e = format!("{:#}", RunIndex::build(&real("rosbag2_talker.mcap"), &map, &cfg).err().unwrap());
    assert!(e.contains("rosbag2_talker.mcap") && e.contains("left camera") && e.contains("/topic"), "{e}");

    let scan = mcap_read::scan(&real("rosbag2_cdr_test.mcap"), |_| {}).unwrap();
    let mut why: Vec<String> = scan.channels.values().map(|c| decode::decoder_for(c).unwrap_err()).collect();
    why.sort();
    assert!(why[0].contains("/array_topic") && why[0].contains("test_msgs/msg/Arrays"), "{why:?}");

    let scan = mcap_read::scan(&real("foxglove_log_protobuf.mcap"), |_| {}).unwrap();
    let ch = scan.channels.values().next().unwrap();
    let e = decode::decoder_for(ch).unwrap_err();
    assert!(e.contains("/text_log") && e.contains("protobuf") && e.contains("foxglove.Log"), "{e}");
}

#[test]
fn windows_checked_by_hand() {
    let path = fixture("run-000-day-ccw.mcap");
    let ds = Arc::new(Dataset::open(&[path.clone()], &TopicMap::default(), &DataConfig::default()).unwrap());
    let loader = Loader::new(ds.clone());
    let run = &ds.runs[0].index;
    let msgs = messages(&path);
    let by_topic = |t: &str| -> Vec<(u64, Vec<u8>)> { msgs.iter().filter(|m| m.0 == t).map(|m| (m.2, m.3.clone())).collect() };
    let left = by_topic("/camera/left/image_raw/compressed");
    let right = by_topic("/camera/right/image_raw/compressed");
    let steer = by_topic("/car/steering");
    let motor = by_topic("/car/motor");
    let f32_of = |b: &[u8]| f32::from_le_bytes(b[4..8].try_into().unwrap());
    let jpeg_of = |b: &[u8]| {
        // Independent of drive's CDR reader: the JPEG starts at the SOI marker.
        let i = b.windows(3).position(|w| w == [0xff, 0xd8, 0xff]).unwrap();
        image::load_from_memory(&b[i..]).unwrap().to_rgb8()
    };

    let (hw, plane) = (168usize, 94 * 168usize);
    let end = 45u32;
    let mut x = vec![0f32; 36 * plane];
    let mut y = vec![0f32; 24];
    loader.sample(Sample { run: 0, end, flip: false }, &mut x, &mut y).unwrap();
    let mut xf = vec![0f32; 36 * plane];
    let mut yf = vec![0f32; 24];
    loader.sample(Sample { run: 0, end, flip: true }, &mut xf, &mut yf).unwrap();

    // Inputs: frames 30, 33, ..., 45 (oldest first); channel 6*i + 3*camera + colour.
    for i in 0..6 {
        let fi = 30 + 3 * i;
        assert_eq!(run.frames[fi].t_ns, left[fi].0);
        let l = jpeg_of(&left[fi].1);
        let r = jpeg_of(&right[fi].1);
        for (h, w) in [(0usize, 0usize), (10, 100), (50, 7), (93, 167), (47, 84)] {
            for k in 0..3 {
                let want_l = l.get_pixel(w as u32, h as u32)[k] as f32 / 255.0 - 0.5;
                let want_r = r.get_pixel(w as u32, h as u32)[k] as f32 / 255.0 - 0.5;
                assert_eq!(x[(6 * i + k) * plane + h * hw + w], want_l, "frame {i} left");
                assert_eq!(x[(6 * i + 3 + k) * plane + h * hw + w], want_r, "frame {i} right");
                // Flip: the left input is the mirrored right camera, and vice versa.
                assert_eq!(xf[(6 * i + k) * plane + h * hw + (hw - 1 - w)], want_r, "flipped frame {i} left");
                assert_eq!(xf[(6 * i + 3 + k) * plane + h * hw + (hw - 1 - w)], want_l, "flipped frame {i} right");
            }
        }
    }
    // Targets: commands at frames 45, 48, ..., 78, scaled by 1/99; flip mirrors steering.
    for j in 0..12 {
        let fi = 45 + 3 * j;
        let s = f32_of(&steer[fi].1) as f64 / 99.0;
        let m = f32_of(&motor[fi].1) as f64 / 99.0;
        assert!((y[2 * j] as f64 - s).abs() < 1e-6 && (y[2 * j + 1] as f64 - m).abs() < 1e-6, "step {j}");
        assert!((yf[2 * j] as f64 - (1.0 - s)).abs() < 1e-6 && yf[2 * j + 1] == y[2 * j + 1], "flipped step {j}");
    }
}
