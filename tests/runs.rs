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
    // The idle second is 17% of this 6-s run: over the 10% that is worth a word.
    assert_eq!(run.warnings.len(), 1, "{:?}", run.warnings);
    assert!(run.warnings[0].starts_with("the 'not in a driving state' rule drops 30 of 180 frames (17%)"), "{:?}", run.warnings);
}

use std::sync::Arc;

use drive::runs::dataset::{Dataset, Sample};
use drive::runs::decode::{self, Decoder};
use drive::runs::loader::Loader;
use drive::runs::mcap_read;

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
    let ds = Arc::new(Dataset::open(std::slice::from_ref(&path), &TopicMap::default(), &DataConfig::default()).unwrap());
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

mod splits {
    use super::*;
    use drive::runs::split::{epoch_samples, split};
    use std::collections::HashSet;

    fn fixtures(cfg: &DataConfig) -> Dataset {
        let files = vec![fixture("run-000-day-ccw.mcap"), fixture("run-001-night-cw.mcap")];
        Dataset::open(&files, &TopicMap::default(), cfg).unwrap()
    }

    #[test]
    fn validation_runs_are_never_trained_on_and_splits_are_deterministic() {
        let cfg = DataConfig { val_fraction: 0.25, val_min: 0, ..DataConfig::default() };
        let ds = fixtures(&cfg);
        let s = split(&ds, 7);
        assert_eq!((s.train_runs.len(), s.val_runs.len()), (1, 1));
        assert!(s.train_pool.iter().all(|x| s.train_runs.contains(&x.run)));
        assert!(s.val.iter().all(|x| s.val_runs.contains(&x.run)));
        // Both twins of every training window are in the pool: 102 windows x 2.
        assert_eq!(s.train_pool.len(), 204);
        // 25% of the 204 validation samples, drawn once.
        assert!((30..80).contains(&s.val.len()), "{}", s.val.len());
        let again = split(&ds, 7);
        assert_eq!(again.val, s.val);
        let seeds: HashSet<Vec<u32>> = (0..8).map(|k| split(&ds, k).val_runs).collect();
        assert_eq!(seeds.len(), 2, "the seed picks which run validates");
    }

    #[test]
    fn epochs_are_redrawn_from_seed_and_epoch() {
        let cfg = DataConfig { epoch_fraction: 0.5, ..DataConfig::default() };
        let ds = fixtures(&cfg);
        let s = split(&ds, 3);
        let e1 = epoch_samples(&s, &cfg, 3, 1);
        let e2 = epoch_samples(&s, &cfg, 3, 2);
        assert!((60..150).contains(&e1.len()), "{}", e1.len());
        assert_ne!(e1, e2);
        assert_eq!(e1, epoch_samples(&s, &cfg, 3, 1));
        let fixed = DataConfig { samples_per_epoch: Some(500), ..cfg.clone() };
        let e = epoch_samples(&s, &fixed, 3, 1);
        assert_eq!(e.len(), 500, "a fixed count larger than the pool cycles through it");
        let paper = DataConfig::default();
        let tiny = epoch_samples(&s, &paper, 3, 1);
        assert!(tiny.len() < 5, "0.1% of 204 samples: {}", tiny.len());
    }

    #[test]
    fn sparse_pool_is_fixed_and_epochs_draw_only_from_it() {
        let cfg = DataConfig { sparse: Some(0.1), epoch_fraction: 0.5, ..DataConfig::default() };
        let ds = fixtures(&cfg);
        let s = split(&ds, 5);
        assert!((8..40).contains(&s.train_pool.len()), "{}", s.train_pool.len());
        assert_eq!(split(&ds, 5).train_pool, s.train_pool);
        let pool: HashSet<_> = s.train_pool.iter().copied().collect();
        for e in 1..5 {
            assert!(epoch_samples(&s, &cfg, 5, e).iter().all(|x| pool.contains(x)));
        }
    }

    #[test]
    fn balanced_validation_flattens_the_steering_motor_histogram() {
        let hist = |balanced: bool| {
            let cfg = DataConfig { val_fraction: 0.4, val_min: 0, val_balanced: balanced, ..DataConfig::default() };
            let ds = fixtures(&cfg);
            let s = split(&ds, 7);
            let mut counts = std::collections::HashMap::new();
            for x in &s.val {
                let (st, mo) = ds.step0(*x);
                *counts.entry(((st * 16.0) as usize, (mo * 16.0) as usize)).or_insert(0usize) += 1;
            }
            let max = *counts.values().max().unwrap() as f64;
            max / s.val.len() as f64
        };
        let (plain, balanced) = (hist(false), hist(true));
        assert!(balanced < plain, "largest bin share {balanced:.2} balanced vs {plain:.2} plain");
    }
}

mod decoders {
    use super::*;
    use base64::Engine;
    use drive::ros::cdr::CdrWriter;
    use drive::runs::mcap_read::ChannelInfo;

    fn channel(encoding: &str, schema: &str) -> ChannelInfo {
        let schema = Arc::new(drive::runs::mcap_read::SchemaInfo { name: schema.into(), encoding: "x".into(), data: vec![] });
        ChannelInfo { id: 1, topic: "/t".into(), message_encoding: encoding.into(), schema: Some(schema) }
    }

    #[test]
    fn foxglove_json_compressed_image() {
        let jpeg = {
            let msgs = messages(&fixture("run-000-day-ccw.mcap"));
            let m = &msgs.iter().find(|m| m.0 == "/camera/left/image_raw/compressed").unwrap().3;
            let i = m.windows(3).position(|w| w == [0xff, 0xd8, 0xff]).unwrap();
            m[i..].to_vec()
        };
        let json = serde_json::json!({
            "timestamp": {"sec": 12, "nsec": 5},
            "frame_id": "cam",
            "format": "jpeg",
            "data": base64::engine::general_purpose::STANDARD.encode(&jpeg),
        });
        let d = decode::decoder_for(&channel("json", "foxglove.CompressedImage")).unwrap();
        let (img, info) = decode::image(d, json.to_string().as_bytes()).unwrap();
        assert_eq!(img.dimensions(), (168, 94));
        assert_eq!(info.stamp_ns, Some(12_000_000_005));
        let want = image::load_from_memory(&jpeg).unwrap().to_rgb8();
        assert!(img == want);
        assert!(decode::image(d, b"{\"format\": \"jpeg\"}").is_err());
        // JSON numbers for controls, by field path.
        let j = decode::decoder_for(&channel("json", "my.Controls")).unwrap();
        assert_eq!(decode::scalar(j, "cmd.steer", br#"{"cmd": {"steer": 0.25}}"#).unwrap(), 0.25);
        assert!(decode::scalar(j, "cmd.gas", br#"{"cmd": {"steer": 0.25}}"#).is_err());
    }

    #[test]
    fn ackermann_drive_stamped_fields() {
        let mut w = CdrWriter::new();
        w.i32(1);
        w.u32(2);
        w.string("base_link");
        for v in [0.2f32, 0.0, 1.5, 0.1, 0.0] {
            w.f32(v);
        }
        let b = w.finish();
        let d = decode::decoder_for(&channel("cdr", "ackermann_msgs/msg/AckermannDriveStamped")).unwrap();
        assert_eq!(decode::scalar(d, "drive.steering_angle", &b).unwrap(), 0.2f32 as f64);
        assert_eq!(decode::scalar(d, "drive.speed", &b).unwrap(), 1.5);
        let e = decode::scalar(d, "drive.throttle", &b).unwrap_err().to_string();
        assert!(e.contains("drive.throttle"), "{e}");
        // The example F1TENTH map scales steering_angle in [-0.4189, 0.4189] rad.
        let map = TopicMap::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/topics-f1tenth.toml")).unwrap();
        assert!((map.steering.scale(0.0) - 0.5).abs() < 1e-9);
        assert_eq!(map.steering.field, "drive.steering_angle");
    }

    #[test]
    fn raw_image_encodings() {
        let raw = |enc: &str, ch: usize, px: &[u8]| {
            let mut w = CdrWriter::new();
            w.i32(0);
            w.u32(0);
            w.string("cam");
            w.u32(1); // height
            w.u32(2); // width
            w.string(enc);
            w.u8(0);
            w.u32((2 * ch) as u32);
            w.bytes(px);
            w.finish()
        };
        let d = Decoder::RawImage;
        let (i, _) = decode::image(d, &raw("bgr8", 3, &[1, 2, 3, 4, 5, 6])).unwrap();
        assert_eq!(i.as_raw(), &vec![3, 2, 1, 6, 5, 4]);
        let (i, _) = decode::image(d, &raw("mono8", 1, &[9, 7])).unwrap();
        assert_eq!(i.as_raw(), &vec![9, 9, 9, 7, 7, 7]);
        let e = decode::image(d, &raw("rgb8", 3, &[1, 2, 3])).unwrap_err().to_string();
        assert!(e.contains("needs more than"), "{e}");
        let e = decode::image(d, &raw("16UC1", 2, &[0; 4])).unwrap_err().to_string();
        assert!(e.contains("16UC1"), "{e}");
    }
}
