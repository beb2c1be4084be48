//! `drive pilot`: the ROS 2 node `drive_pilot`. It takes the topic map's
//! two camera topics, pairs them by header stamp as training did, feeds
//! every pair to a [`Pilot`] (which keeps its own 0.1 s spacing from the
//! stamps) and publishes each command on the map's command topics in the
//! map's units, with all twelve steps and the latency on topics of its own.
//!
//! Safety comes first in the loop: no new pair for `stale` publishes a
//! stop, three undecodable frames in a row publish a stop, nothing is
//! published while a person drives, and a signal publishes a stop before
//! the node exits.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use ros2_client::dds::rustdds::mio1::{Events, Interest, Poll, Token};
use ros2_client::{Node, Publisher, Subscription};

use super::msgs::{AckermannDrive, AckermannDriveStamped, Bool, CompressedImage, Float32, Float32MultiArray, Header, Image, Int32, MultiArrayDimension, MultiArrayLayout, Time, UInt8};
use super::pairing::{Pairing, Picture, Received, Side};
use super::{Graph, command_qos, sensor_qos, topic};
use crate::pilot::{Command, Pilot};
use crate::topics::TopicMap;

/// Topics of the node's own, beside the map's command topics.
pub const STEPS_TOPIC: &str = "/drive/steps";
pub const LATENCY_TOPIC: &str = "/drive/latency_ms";

/// The message type of a camera topic.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ImageType {
    /// `sensor_msgs/CompressedImage`.
    Compressed,
    /// `sensor_msgs/Image` (rgb8 or bgr8).
    Raw,
}

impl ImageType {
    /// As image_transport names topics: `.../compressed` carries compressed images.
    pub fn of_topic(t: &str) -> Self {
        if t.ends_with("/compressed") { Self::Compressed } else { Self::Raw }
    }
}

/// The std_msgs type of the intervention or state topic.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ScalarType {
    Bool,
    Uint8,
    Int32,
    Float32,
}

pub struct Options {
    pub graph: Graph,
    pub map: TopicMap,
    pub image_type: Option<ImageType>,
    pub stale: Duration,
    /// Highest motor command, in the map's units.
    pub max_speed: Option<f64>,
    /// `max_stereo_offset` of the checkpoint's data config.
    pub max_stereo_offset: f64,
    pub person_type: Option<ScalarType>,
    pub progress: bool,
}

/// What a run of the node did, printed when it stops.
#[derive(Debug, Default, Clone, serde::Serialize)]
pub struct Report {
    pub left_images: usize,
    pub right_images: usize,
    pub pairs: usize,
    pub unpaired: usize,
    pub commands: usize,
    pub stops: usize,
    pub bad_frames: usize,
    pub held_for_person: usize,
    /// Left frames that never arrived, from the gaps in their stamps (a
    /// camera's drops, or frames the node fell behind on: its readers keep
    /// the last 5 and drop older ones rather than queue).
    pub frames_lost: usize,
    pub median_latency_ms: Option<f64>,
    pub p99_latency_ms: Option<f64>,
}

/// How commands leave the node: one AckermannDriveStamped carrying both
/// controls, or one Float32 per control.
enum Output {
    Ackermann { publisher: Publisher<AckermannDriveStamped>, steering: String, motor: String },
    Floats { steering: Publisher<Float32>, motor: Publisher<Float32> },
}

impl Output {
    fn new(node: &mut Node, map: &TopicMap) -> Result<Self> {
        let (s, m) = (&map.steering, &map.motor);
        let qos = command_qos();
        if s.topic == m.topic {
            let field = |f: &str| -> Result<String> {
                let name = f.strip_prefix("drive.").unwrap_or("");
                if AckermannDrive::default().field_mut(name).is_none() {
                    bail!("{}: field '{f}' is not one of AckermannDriveStamped's drive.* fields", s.topic);
                }
                Ok(name.to_string())
            };
            let t = topic(node, &s.topic, crate::ros::msgs::ACKERMANN, &qos)?;
            let publisher = node.create_publisher(&t, None).map_err(|e| anyhow::anyhow!("publisher on {}: {e:?}", s.topic))?;
            return Ok(Self::Ackermann { publisher, steering: field(&s.field)?, motor: field(&m.field)? });
        }
        for c in [s, m] {
            if c.field != "data" {
                bail!("{}: field '{}': a control on a topic of its own is published as std_msgs/Float32 `data`", c.topic, c.field);
            }
        }
        let float = |node: &mut Node, name: &str| -> Result<Publisher<Float32>> {
            let t = topic(node, name, crate::ros::msgs::FLOAT32, &qos)?;
            node.create_publisher(&t, None).map_err(|e| anyhow::anyhow!("publisher on {name}: {e:?}"))
        };
        Ok(Self::Floats { steering: float(node, &s.topic)?, motor: float(node, &m.topic)? })
    }

    fn send(&self, stamp_ns: u64, steering: f64, motor: f64) {
        let r = match self {
            Output::Ackermann { publisher, steering: sf, motor: mf } => {
                let mut drive = AckermannDrive::default();
                *drive.field_mut(sf).expect("checked in new") = steering as f32;
                *drive.field_mut(mf).expect("checked in new") = motor as f32;
                let header = Header { stamp: Time::from_nanos(stamp_ns), frame_id: "base_link".into() };
                publisher.publish(AckermannDriveStamped { header, drive }).map_err(|e| format!("{e:?}"))
            }
            Output::Floats { steering: sp, motor: mp } => sp
                .publish(Float32 { data: steering as f32 })
                .and_then(|_| mp.publish(Float32 { data: motor as f32 }))
                .map_err(|e| format!("{e:?}")),
        };
        if let Err(e) = r {
            eprintln!("drive pilot: publishing a command failed: {e}");
        }
    }
}

/// Whether a person drives now, from the map's intervention topic (if it
/// names one) or else its driving-state topic (a mode among `driving` is
/// a person's: those are the modes recordings were trained on).
enum PersonSignal {
    Bool(Subscription<Bool>),
    Uint8(Subscription<UInt8>),
    Int32(Subscription<Int32>),
    Float32(Subscription<Float32>),
}

struct Person {
    signal: PersonSignal,
    /// Values meaning "a person drives".
    person: Vec<f64>,
    topic: String,
    now: bool,
}

impl Person {
    fn new(node: &mut Node, map: &TopicMap, ty: Option<ScalarType>) -> Result<Option<Self>> {
        let (name, person, default) = match (&map.intervention, &map.state) {
            (Some(i), _) => (i.topic.clone(), i.active.clone(), ScalarType::Bool),
            (None, Some(s)) => (s.topic.clone(), s.driving.iter().map(|&v| v as f64).collect(), ScalarType::Uint8),
            (None, None) => return Ok(None),
        };
        let ty = ty.unwrap_or(default);
        let ros = match ty {
            ScalarType::Bool => "std_msgs/msg/Bool",
            ScalarType::Uint8 => "std_msgs/msg/UInt8",
            ScalarType::Int32 => "std_msgs/msg/Int32",
            ScalarType::Float32 => "std_msgs/msg/Float32",
        };
        let t = topic(node, &name, ros, &command_qos())?;
        let err = |e| anyhow::anyhow!("subscribing to {name}: {e:?}");
        let qos = Some(sensor_qos());
        let signal = match ty {
            ScalarType::Bool => PersonSignal::Bool(node.create_subscription(&t, qos).map_err(err)?),
            ScalarType::Uint8 => PersonSignal::Uint8(node.create_subscription(&t, qos).map_err(err)?),
            ScalarType::Int32 => PersonSignal::Int32(node.create_subscription(&t, qos).map_err(err)?),
            ScalarType::Float32 => PersonSignal::Float32(node.create_subscription(&t, qos).map_err(err)?),
        };
        Ok(Some(Self { signal, person, topic: name, now: false }))
    }

    /// Reads what arrived; true when the person/autonomy state changed.
    fn update(&mut self) -> bool {
        fn last<M: 'static + serde::de::DeserializeOwned>(s: &Subscription<M>, f: impl Fn(&M) -> f64) -> Option<f64> {
            let mut v = None;
            while let Ok(Some((m, _))) = s.take() {
                v = Some(f(&m));
            }
            v
        }
        let v = match &self.signal {
            PersonSignal::Bool(s) => last(s, |m| f64::from(u8::from(m.data))),
            PersonSignal::Uint8(s) => last(s, |m| m.data as f64),
            PersonSignal::Int32(s) => last(s, |m| m.data as f64),
            PersonSignal::Float32(s) => last(s, |m| m.data as f64),
        };
        let Some(v) = v else { return false };
        let now = self.person.contains(&v);
        std::mem::replace(&mut self.now, now) != now
    }
}

enum Camera {
    Compressed(Subscription<CompressedImage>),
    Raw(Subscription<Image>),
}

impl Camera {
    fn new(node: &mut Node, name: &str, ty: ImageType) -> Result<Self> {
        let (ros, qos) = (if ty == ImageType::Compressed { crate::ros::msgs::COMPRESSED_IMAGE } else { "sensor_msgs/msg/Image" }, sensor_qos());
        let t = topic(node, name, ros, &qos)?;
        let err = |e| anyhow::anyhow!("subscribing to {name}: {e:?}");
        Ok(match ty {
            ImageType::Compressed => Camera::Compressed(node.create_subscription(&t, Some(qos)).map_err(err)?),
            ImageType::Raw => Camera::Raw(node.create_subscription(&t, Some(qos)).map_err(err)?),
        })
    }

    fn take(&self) -> Option<Received> {
        let at = Instant::now();
        match self {
            Camera::Compressed(s) => {
                let (m, _) = s.take().ok().flatten()?;
                Some(Received { stamp_ns: m.header.stamp.nanos(), at, picture: Picture::Compressed(m.data) })
            }
            Camera::Raw(s) => {
                let (m, _) = s.take().ok().flatten()?;
                Some(Received { stamp_ns: m.header.stamp.nanos(), at, picture: Picture::Raw { width: m.width, height: m.height, encoding: m.encoding, step: m.step, data: m.data } })
            }
        }
    }

    fn register(&mut self, poll: &Poll, token: Token) -> std::io::Result<()> {
        match self {
            Camera::Compressed(s) => poll.registry().register(s, token, Interest::READABLE),
            Camera::Raw(s) => poll.registry().register(s, token, Interest::READABLE),
        }
    }
}

/// RGB8 rows without padding, from an Image's rgb8 or bgr8 pixels.
fn rgb8(width: u32, height: u32, encoding: &str, step: u32, data: &[u8]) -> Result<Vec<u8>> {
    let (w, h, step) = (width as usize, height as usize, step as usize);
    let bgr = match encoding {
        "rgb8" => false,
        "bgr8" => true,
        other => bail!("encoding '{other}': the node takes rgb8 or bgr8 Images (or CompressedImage)"),
    };
    if w == 0 || h == 0 || step < 3 * w || data.len() < step * (h - 1) + 3 * w {
        bail!("a {w}x{h} image with row step {step} needs {} bytes, got {}", step * h.saturating_sub(1) + 3 * w, data.len());
    }
    let mut out = Vec::with_capacity(w * h * 3);
    for row in data.chunks(step).take(h) {
        for px in row[..3 * w].chunks_exact(3) {
            out.extend_from_slice(&if bgr { [px[2], px[1], px[0]] } else { [px[0], px[1], px[2]] });
        }
    }
    Ok(out)
}

fn push(pilot: &mut Pilot, t: u64, l: &Picture, r: &Picture) -> Result<Option<Command>> {
    match (l, r) {
        (Picture::Compressed(a), Picture::Compressed(b)) => pilot.push_jpeg_at(t, a, b),
        (Picture::Raw { width, height, encoding, step, data }, Picture::Raw { width: w2, height: h2, encoding: e2, step: s2, data: d2 }) => {
            if (width, height) != (w2, h2) {
                bail!("left {width}x{height} and right {w2}x{h2} differ");
            }
            let (a, b) = (rgb8(*width, *height, encoding, *step, data)?, rgb8(*w2, *h2, e2, *s2, d2)?);
            pilot.push_rgb_at(t, &a, &b, *width as usize, *height as usize)
        }
        _ => bail!("the two cameras send different image types"),
    }
}

/// The node's outputs and its safety state.
struct Commander {
    out: Output,
    steps: Publisher<Float32MultiArray>,
    latency: Publisher<Float32>,
    map: TopicMap,
    max_speed: Option<f64>,
    /// A command went out since the last stop.
    moving: bool,
    report: Report,
    latencies: Vec<f64>,
    /// When the last pair came, its stamp, and undecodable pairs in a row.
    last_pair: Instant,
    last_stamp: u64,
    bad_in_row: usize,
}

impl Commander {
    fn new(node: &mut Node, map: &TopicMap, max_speed: Option<f64>) -> Result<Self> {
        let t = topic(node, STEPS_TOPIC, "std_msgs/msg/Float32MultiArray", &command_qos())?;
        let steps = node.create_publisher(&t, None).map_err(|e| anyhow::anyhow!("publisher on {STEPS_TOPIC}: {e:?}"))?;
        let t = topic(node, LATENCY_TOPIC, crate::ros::msgs::FLOAT32, &command_qos())?;
        let latency = node.create_publisher(&t, None).map_err(|e| anyhow::anyhow!("publisher on {LATENCY_TOPIC}: {e:?}"))?;
        Ok(Self {
            out: Output::new(node, map)?,
            steps,
            latency,
            map: map.clone(),
            max_speed,
            moving: false,
            report: Report::default(),
            latencies: Vec::new(),
            last_pair: Instant::now(),
            last_stamp: 0,
            bad_in_row: 0,
        })
    }

    /// One stereo pair: to the pilot, and its command out unless a person drives.
    fn pair(&mut self, pilot: &mut Pilot, l: &Received, r: &Received, person_drives: bool) {
        self.report.pairs += 1;
        self.last_pair = Instant::now();
        // Stamps a second or more back: the camera (or a looping replay) started over.
        if l.stamp_ns + 1_000_000_000 < self.last_stamp {
            eprintln!("drive pilot: frame stamps went back {:.1} s: starting over", (self.last_stamp - l.stamp_ns) as f64 / 1e9);
            pilot.reset();
        }
        self.last_stamp = l.stamp_ns;
        match push(pilot, l.stamp_ns, &l.picture, &r.picture) {
            Ok(cmd) => {
                self.bad_in_row = 0;
                match cmd {
                    Some(_) if person_drives => self.report.held_for_person += 1,
                    Some(cmd) => self.command(l.stamp_ns, &cmd, l.at.max(r.at)),
                    None => {}
                }
            }
            Err(e) => {
                self.report.bad_frames += 1;
                self.bad_in_row += 1;
                if self.report.bad_frames <= 3 {
                    eprintln!("drive pilot: skipped a frame pair stamped {:.3} s: {e:#}", l.stamp_ns as f64 / 1e9);
                }
                if self.bad_in_row == 3 && !person_drives {
                    self.stop(l.stamp_ns, "3 frame pairs in a row could not be used");
                }
            }
        }
    }

    fn finish(mut self, pairing: &Pairing) -> Report {
        self.report.unpaired = pairing.unpaired;
        self.report.frames_lost = pairing.lost;
        let mut l = self.latencies.clone();
        l.sort_by(f64::total_cmp);
        let at = |q: f64| (!l.is_empty()).then(|| l[((l.len() - 1) as f64 * q).round() as usize]);
        (self.report.median_latency_ms, self.report.p99_latency_ms) = (at(0.5), at(0.99));
        self.report
    }

    fn stop(&mut self, stamp_ns: u64, why: &str) {
        let (s, m) = (&self.map.steering, &self.map.motor);
        self.out.send(stamp_ns, s.neutral.unwrap_or_else(|| s.unscale(0.5)), m.neutral.unwrap_or(m.min));
        self.moving = false;
        self.report.stops += 1;
        eprintln!("drive pilot: stop published: {why}");
    }

    fn command(&mut self, stamp_ns: u64, cmd: &Command, arrived: Instant) {
        let motor = self.max_speed.map_or(cmd.motor, |v| cmd.motor.min(v));
        self.out.send(stamp_ns, cmd.steering, motor);
        let (s, m) = (&self.map.steering, &self.map.motor);
        let data: Vec<f32> = cmd.steps.iter().flat_map(|[a, b]| [s.unscale(*a as f64) as f32, m.unscale(*b as f64) as f32]).collect();
        let dim = |label: &str, size: usize, stride: usize| MultiArrayDimension { label: label.into(), size: size as u32, stride: stride as u32 };
        let layout = MultiArrayLayout { dim: vec![dim("step", cmd.steps.len(), 2 * cmd.steps.len()), dim("steering_motor", 2, 2)], data_offset: 0 };
        let _ = self.steps.publish(Float32MultiArray { layout, data });
        let ms = arrived.elapsed().as_secs_f64() * 1e3;
        let _ = self.latency.publish(Float32 { data: ms as f32 });
        self.latencies.push(ms);
        self.moving = true;
        self.report.commands += 1;
    }
}

/// Runs the node until `stop` is set (SIGINT, SIGTERM); publishes a stop then.
pub fn run(mut pilot: Pilot, o: Options, stop: Arc<AtomicBool>) -> Result<Report> {
    let (ctx, mut node) = o.graph.join("drive_pilot")?;
    let map = o.map.clone();
    let mono = map.left.topic == map.right.topic;
    let ty = |t: &str| o.image_type.unwrap_or_else(|| ImageType::of_topic(t));
    let mut left = Camera::new(&mut node, &map.left.topic, ty(&map.left.topic))?;
    let mut right = if mono { None } else { Some(Camera::new(&mut node, &map.right.topic, ty(&map.right.topic))?) };
    let mut person = Person::new(&mut node, &map, o.person_type)?;
    let mut c = Commander::new(&mut node, &map, o.max_speed)?;
    let mut poll = Poll::new()?;
    left.register(&poll, Token(0))?;
    if let Some(r) = right.as_mut() {
        r.register(&poll, Token(1))?;
    }
    let mut events = Events::with_capacity(16);
    let mut pairing = Pairing::new(mono, o.max_stereo_offset);
    let (mut last_status, mut seen_at) = (Instant::now(), (0usize, 0usize));
    if o.progress {
        let cams = if mono { map.left.topic.clone() } else { format!("{} + {}", map.left.topic, map.right.topic) };
        eprintln!("drive pilot: node drive_pilot on domain {}: cameras {cams}; commands on {}; steps on {STEPS_TOPIC}, latency on {LATENCY_TOPIC}", o.graph.domain, commands_topics(&map));
    }
    while !stop.load(Ordering::SeqCst) {
        // A signal interrupts the wait: the loop's condition sees it.
        if let Err(e) = poll.poll(&mut events, Some(Duration::from_millis(20)))
            && e.kind() != std::io::ErrorKind::Interrupted
        {
            return Err(e.into());
        }
        if let Some(p) = person.as_mut()
            && p.update()
        {
            eprintln!("drive pilot: {}: {}", p.topic, if p.now { "a person drives: publishing nothing" } else { "autonomy: publishing commands" });
        }
        let person_drives = person.as_ref().is_some_and(|p| p.now);
        let mut arrived: Vec<(Side, Received)> = Vec::new();
        while let Some(r) = left.take() {
            arrived.push((Side::Left, r));
        }
        while let Some(r) = right.as_ref().and_then(Camera::take) {
            arrived.push((Side::Right, r));
        }
        for (side, r) in arrived {
            match side {
                Side::Left => c.report.left_images += 1,
                Side::Right => c.report.right_images += 1,
            }
            if let Some((l, r)) = pairing.push(side, r) {
                c.pair(&mut pilot, &l, &r, person_drives);
            }
        }
        if c.moving && !person_drives && c.last_pair.elapsed() > o.stale {
            c.stop(c.last_stamp, &format!("no new frame pair for {} ms", o.stale.as_millis()));
        }
        if last_status.elapsed() > Duration::from_secs(5) {
            last_status = Instant::now();
            let heard = (c.report.left_images, c.report.right_images);
            let quiet = [(&map.left.topic, heard.0 == seen_at.0), (&map.right.topic, !mono && heard.1 == seen_at.1)];
            for (name, _) in quiet.iter().filter(|q| q.1) {
                silent(&ctx, name, ty(name), o.graph.domain)?;
            }
            seen_at = heard;
            if o.progress && c.report.pairs > 0 {
                eprintln!("drive pilot: {} pairs, {} commands, {} stops, {} bad frames", c.report.pairs, c.report.commands, c.report.stops, c.report.bad_frames);
            }
        }
    }
    c.stop(c.last_stamp, "the node is stopping (SIGINT or SIGTERM)");
    // Reliable writers resend until acknowledged: give the stop a moment.
    std::thread::sleep(Duration::from_millis(300));
    Ok(c.finish(&pairing))
}

/// A camera topic that sent nothing for 5 s: a line saying so, or an error
/// when the graph has it under another type (which DDS never matches).
fn silent(ctx: &ros2_client::Context, name: &str, want: ImageType, domain: u16) -> Result<()> {
    let ours = if want == ImageType::Compressed { "sensor_msgs::msg::dds_::CompressedImage_" } else { "sensor_msgs::msg::dds_::Image_" };
    let types = super::types_on_graph(ctx, name);
    if let Some(other) = types.iter().find(|t| t.as_str() != ours) {
        bail!("{name} is published as {other}, but the node subscribes to it as {ours}: pass --image-type, or fix the topic map");
    }
    eprintln!("drive pilot: no images on {name} in the last 5 s: is its camera publishing on domain {domain}, on an interface this node uses?");
    Ok(())
}

fn commands_topics(map: &TopicMap) -> String {
    if map.steering.topic == map.motor.topic {
        format!("{} ({}, {})", map.steering.topic, map.steering.field, map.motor.field)
    } else {
        format!("{} and {}", map.steering.topic, map.motor.topic)
    }
}
