//! Writes a run as a rosbag2-style MCAP file: profile `ros2`, CDR messages,
//! `ros2msg` schemas, zstd chunks with indexes and a summary, so `drive
//! inspect`, Foxglove and the Python `mcap-ros2-support` reader all read it
//! like a bag recorded on a car.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};

use crate::ros::msgs::{self, CompressedImage, Header, Imu, Time};
use crate::topics::TopicMap;

const QOS: &str = "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false";

/// Driving-mode values on the state topic.
pub const MODE_IDLE: u8 = 0;
pub const MODE_HUMAN: u8 = 1;
pub const MODE_AUTONOMOUS: u8 = 2;

/// How the controls go out: one std_msgs Float32 topic each, or both in
/// one `AckermannDriveStamped` (a map whose fields are `drive.*`).
enum Controls {
    Float { steering: u16, motor: u16 },
    Ackermann { channel: u16 },
}

struct Channels {
    left: u16,
    right: u16,
    controls: Controls,
    mode: Option<u16>,
    imu: u16,
    wheel: u16,
    intervention: Option<u16>,
}

/// One tick's worth of messages.
pub struct TickMessages<'a> {
    pub stamp_ns: u64,
    pub left_jpeg: &'a [u8],
    pub right_jpeg: &'a [u8],
    pub steering: f32,
    pub motor: f32,
    pub mode: u8,
    pub imu: Imu,
    pub wheel_speed: f32,
    /// Whether a person has taken over (written only where the topic map names an intervention topic).
    pub intervened: bool,
}

pub struct RunWriter {
    writer: Writer<BufWriter<File>>,
    ch: Channels,
    topics: TopicMap,
    /// Messages written per topic, for a bag folder's metadata.
    pub counts: BTreeMap<String, (String, usize)>,
    seq: u32,
    tmp: PathBuf,
    path: PathBuf,
    /// The overlay image's and the annotations' channels, once the first is written.
    overlay: Option<(u16, u16)>,
}

impl RunWriter {
    /// Starts writing to a temporary sibling of `path`; [`RunWriter::finish`] renames it.
    pub fn create(path: &Path, topics: &TopicMap, metadata: BTreeMap<String, String>) -> Result<Self> {
        let name = path.file_name().context("output has no file name")?.to_string_lossy().to_string();
        let tmp = path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
        let file = File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        // Chunks of 256 KiB: a cut-off recording loses at most the last few hundred milliseconds.
        let opts = WriteOptions::new()
            .profile("ros2")
            .library(concat!("drive ", env!("CARGO_PKG_VERSION")))
            .compression(Some(Compression::Zstd))
            .chunk_size(Some(256 << 10));
        let mut w = opts.create(BufWriter::new(file)).context("starting the MCAP writer")?;
        let image = w.add_schema(msgs::COMPRESSED_IMAGE, "ros2msg", msgs::COMPRESSED_IMAGE_SCHEMA.as_bytes())?;
        let float = w.add_schema(msgs::FLOAT32, "ros2msg", msgs::FLOAT32_SCHEMA.as_bytes())?;
        let uint8 = w.add_schema(msgs::UINT8, "ros2msg", msgs::UINT8_SCHEMA.as_bytes())?;
        let imu = w.add_schema(msgs::IMU, "ros2msg", msgs::IMU_SCHEMA.as_bytes())?;
        let meta = BTreeMap::from([("offered_qos_profiles".to_string(), QOS.to_string())]);
        let mut counts = BTreeMap::new();
        let mut chan = |w: &mut Writer<BufWriter<File>>, schema, topic: &str, ty: &str| {
            counts.insert(topic.to_string(), (ty.to_string(), 0usize));
            w.add_channel(schema, topic, "cdr", &meta)
        };
        // Channel ids in a fixed order (cameras first): the same options give the same bytes.
        let left = chan(&mut w, image, &topics.left.topic, msgs::COMPRESSED_IMAGE)?;
        let right = chan(&mut w, image, &topics.right.topic, msgs::COMPRESSED_IMAGE)?;
        let ackermann = topics.steering.field.starts_with("drive.") && topics.motor.field.starts_with("drive.") && topics.steering.topic == topics.motor.topic;
        let controls = if ackermann {
            let schema = w.add_schema(msgs::ACKERMANN, "ros2msg", msgs::ACKERMANN_SCHEMA.as_bytes())?;
            Controls::Ackermann { channel: chan(&mut w, schema, &topics.steering.topic, msgs::ACKERMANN)? }
        } else {
            Controls::Float {
                steering: chan(&mut w, float, &topics.steering.topic, msgs::FLOAT32)?,
                motor: chan(&mut w, float, &topics.motor.topic, msgs::FLOAT32)?,
            }
        };
        let ch = Channels {
            left,
            right,
            controls,
            // A map without a state topic gets none (as a car that logs no mode).
            mode: match &topics.state {
                Some(s) => Some(chan(&mut w, uint8, &s.topic, msgs::UINT8)?),
                None => None,
            },
            imu: chan(&mut w, imu, topics.imu.as_ref().map_or("/imu/data", |s| &s.topic), msgs::IMU)?,
            wheel: chan(&mut w, float, topics.wheel_speed.as_ref().map_or("/car/wheel_speed", |s| &s.topic), msgs::FLOAT32)?,
            intervention: match &topics.intervention {
                Some(i) => {
                    let schema = w.add_schema(msgs::BOOL, "ros2msg", msgs::BOOL_SCHEMA.as_bytes())?;
                    Some(chan(&mut w, schema, &i.topic, msgs::BOOL)?)
                }
                None => None,
            },
        };
        w.write_metadata(&Metadata { name: "drive.synth".into(), metadata })?;
        Ok(Self { writer: w, ch, topics: topics.clone(), counts, seq: 0, tmp, path: path.to_path_buf(), overlay: None })
    }

    fn put(&mut self, channel_id: u16, t: u64, data: &[u8]) -> Result<()> {
        self.seq += 1;
        if let Some(topic) = self.writer_topic(channel_id)
            && let Some(c) = self.counts.get_mut(&topic)
        {
            c.1 += 1;
        }
        let h = MessageHeader { channel_id, sequence: self.seq, log_time: t, publish_time: t };
        self.writer.write_to_known_channel(&h, data)?;
        Ok(())
    }

    /// A frame's saliency overlay and its annotations
    /// (`crate::predict::OVERLAY_TOPIC`, `ANNOTATIONS_TOPIC`).
    pub fn write_overlay(&mut self, o: &crate::viz::Overlay) -> Result<()> {
        use crate::viz::annotations::{IMAGE_ANNOTATIONS, IMAGE_ANNOTATIONS_SCHEMA};
        let (img, ann) = match self.overlay {
            Some(ch) => ch,
            None => {
                let w = &mut self.writer;
                let image = w.add_schema(msgs::COMPRESSED_IMAGE, "ros2msg", msgs::COMPRESSED_IMAGE_SCHEMA.as_bytes())?;
                let schema = w.add_schema(IMAGE_ANNOTATIONS, "ros2msg", IMAGE_ANNOTATIONS_SCHEMA.as_bytes())?;
                let ch = (w.add_channel(image, crate::predict::OVERLAY_TOPIC, "cdr", &BTreeMap::new())?, w.add_channel(schema, crate::predict::ANNOTATIONS_TOPIC, "cdr", &BTreeMap::new())?);
                self.counts.insert(crate::predict::OVERLAY_TOPIC.into(), (msgs::COMPRESSED_IMAGE.into(), 0));
                self.counts.insert(crate::predict::ANNOTATIONS_TOPIC.into(), (IMAGE_ANNOTATIONS.into(), 0));
                self.overlay = Some(ch);
                ch
            }
        };
        let header = Header { stamp: Time::from_nanos(o.stamp_ns), frame_id: "drive_overlay".into() };
        let jpeg = CompressedImage { header, format: "jpeg".into(), data: &o.jpeg }.encode();
        self.put(img, o.stamp_ns, &jpeg)?;
        self.put(ann, o.stamp_ns, &o.annotations)
    }

    /// One camera image; `cam` 0 is left, 1 right.
    pub fn write_image(&mut self, cam: u8, stamp_ns: u64, jpeg: &[u8]) -> Result<()> {
        let (ch, frame) = if cam == 0 { (self.ch.left, "camera_left_optical") } else { (self.ch.right, "camera_right_optical") };
        let img = CompressedImage { header: Header { stamp: Time::from_nanos(stamp_ns), frame_id: frame.into() }, format: "jpeg".into(), data: jpeg };
        self.put(ch, stamp_ns, &img.encode())
    }

    fn writer_topic(&self, channel_id: u16) -> Option<String> {
        let t = &self.topics;
        let ch = &self.ch;
        let named = |id: u16| -> Option<String> {
            if id == ch.left {
                return Some(t.left.topic.clone());
            }
            if id == ch.right {
                return Some(t.right.topic.clone());
            }
            match ch.controls {
                Controls::Float { steering, .. } if steering == id => return Some(t.steering.topic.clone()),
                Controls::Float { motor, .. } if motor == id => return Some(t.motor.topic.clone()),
                Controls::Ackermann { channel } if channel == id => return Some(t.steering.topic.clone()),
                _ => {}
            }
            if Some(id) == ch.mode {
                return t.state.as_ref().map(|s| s.topic.clone());
            }
            if id == ch.imu {
                return Some(t.imu.as_ref().map_or("/imu/data".into(), |s| s.topic.clone()));
            }
            if id == ch.wheel {
                return Some(t.wheel_speed.as_ref().map_or("/car/wheel_speed".into(), |s| s.topic.clone()));
            }
            if Some(id) == ch.intervention {
                return t.intervention.as_ref().map(|i| i.topic.clone());
            }
            None
        };
        named(channel_id)
    }

    /// The controls and state of one tick, and the optional sensors.
    /// `steering` and `motor` are on the 0..99 command scale; they are
    /// written in the topic map's units (`min + cmd / 99 * (max - min)`).
    pub fn write_controls(&mut self, t: u64, steering: f32, motor: f32, mode: u8, imu: &Imu, wheel_speed: f32) -> Result<()> {
        // min + cmd * ((max - min) / 99): exactly cmd for the built-in 0..99 map.
        let units = |c: &crate::topics::ControlTopic, v: f32| (c.min + v as f64 * ((c.max - c.min) / crate::facts::COMMAND_MAX as f64)) as f32;
        let (s, m) = (units(&self.topics.steering, steering), units(&self.topics.motor, motor));
        match self.ch.controls {
            Controls::Float { steering, motor } => {
                self.put(steering, t, &msgs::encode_f32(s))?;
                self.put(motor, t, &msgs::encode_f32(m))?;
            }
            Controls::Ackermann { channel } => {
                let header = Header { stamp: Time::from_nanos(t), frame_id: "base_link".into() };
                self.put(channel, t, &msgs::encode_ackermann(&header, s, m))?;
            }
        }
        if let Some(ch) = self.ch.mode {
            self.put(ch, t, &msgs::encode_u8(mode))?;
        }
        self.put(self.ch.imu, t, &imu.encode())?;
        self.put(self.ch.wheel, t, &msgs::encode_f32(wheel_speed))
    }

    pub fn write_tick(&mut self, m: &TickMessages) -> Result<()> {
        self.write_image(0, m.stamp_ns, m.left_jpeg)?;
        self.write_image(1, m.stamp_ns, m.right_jpeg)?;
        self.write_tick_controls(m.stamp_ns, m.steering, m.motor, m.mode, &m.imu, m.wheel_speed, m.intervened)
    }

    /// A tick's controls, state and sensors, and its intervention flag
    /// where the map names one: what a tick records besides the images.
    #[allow(clippy::too_many_arguments)]
    pub fn write_tick_controls(&mut self, t: u64, steering: f32, motor: f32, mode: u8, imu: &Imu, wheel_speed: f32, intervened: bool) -> Result<()> {
        self.write_controls(t, steering, motor, mode, imu, wheel_speed)?;
        if let Some(ch) = self.ch.intervention {
            self.put(ch, t, &msgs::encode_bool(intervened))?;
        }
        Ok(())
    }

    pub fn finish(mut self) -> Result<PathBuf> {
        self.writer.finish().with_context(|| format!("finishing {}", self.tmp.display()))?;
        let file = self.writer.into_inner().into_inner().map_err(|e| e.into_error());
        file.and_then(|f| f.sync_all()).with_context(|| format!("writing {}", self.tmp.display()))?;
        std::fs::rename(&self.tmp, &self.path)
            .with_context(|| format!("renaming {} to {}", self.tmp.display(), self.path.display()))?;
        Ok(self.path)
    }
}
