//! A trained net over a whole recording, as the car would run it: every
//! stereo frame gets the command the net would have sent at that moment,
//! from that frame and the five frames nearest the 0.1 s steps before it
//! (picked by stamp as the training windows are, so at any camera rate).
//! F-RFCN streams: each frame's CNN half runs once, whatever windows share
//! it; the other nets run on their windows' frames, each decoded once.
//!
//! The result can be written as an MCAP beside the recording's own camera
//! and control topics, with `/drive/predicted/steering` and `/motor` in the
//! recording's units, so Foxglove plots the net against the human.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};
use serde::Serialize;

use burn::module::Module;
use burn::tensor::{Tensor, TensorData};

use crate::checkpoint;
use crate::facts::{CHANNELS, FRAMES, HEIGHT, STEPS, WIDTH};
use crate::models::frfcn::EMBED;
use crate::models::{ModelKind, Net};
use crate::pilot::{Engine, stereo_planes};
use crate::plan::Plan;
use crate::ros::msgs;
use crate::runs::config::DataConfig;
use crate::runs::decode;
use crate::runs::index::RunIndex;
use crate::runs::loader::pixel_lut;
use crate::runs::mcap_read;
use crate::runs::recording::RecordingReader;
use crate::topics::TopicMap;
use crate::viz::annotations;

const STEERING_TOPIC: &str = "/drive/predicted/steering";
const MOTOR_TOPIC: &str = "/drive/predicted/motor";
pub const OVERLAY_TOPIC: &str = "/drive/overlay/left";
pub const ANNOTATIONS_TOPIC: &str = "/drive/annotations";

pub struct Options {
    pub checkpoint: PathBuf,
    pub data: PathBuf,
    /// Topic map of the recording; default: the checkpoint's own.
    pub topics: Option<PathBuf>,
    pub progress: bool,
    pub engine: Engine,
    /// Also draw each predicted frame for Foxglove: the left camera with
    /// the net's saliency, and the recorded and predicted paths over it.
    pub overlay: bool,
    /// Also write a video of the predicted frames (camera, saliency, steering gauge).
    pub video: Option<PathBuf>,
}

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Prediction {
    /// Index of the newest frame among the recording's stereo frames (those `drive inspect` counts).
    pub frame: u32,
    /// The six input frames, oldest first.
    pub frames: Vec<u32>,
    /// Log time of the newest frame's left image.
    pub log_time_ns: u64,
    /// Step-0 command in the recording's units.
    pub steering: f64,
    pub motor: f64,
    /// What the recording holds at that frame, same units (clamped to the topic map's range).
    pub recorded_steering: f64,
    pub recorded_motor: f64,
    /// All twelve steps in the nets' [0, 1] scale, 0.1 s apart.
    pub steps: Vec<[f32; 2]>,
}

#[derive(Serialize)]
pub struct Report {
    pub checkpoint: PathBuf,
    pub net: String,
    pub recording: PathBuf,
    /// F-RFCN: one CNN pass per frame (the car's way).
    pub streaming: bool,
    pub stereo_frames: usize,
    pub predicted_frames: usize,
    /// Frames skipped, with why (unreadable images; each also costs the windows that use it).
    pub skipped: Vec<String>,
    pub topics: TopicMap,
    pub predictions: Vec<Prediction>,
    #[serde(skip)]
    index: Option<RunIndex>,
    /// With `overlay`: one per prediction, in order.
    #[serde(skip)]
    overlays: Vec<crate::viz::Overlay>,
}

/// A predicted frame to draw: its left camera, saliency and the net's step 0.
struct Drawn<'a> {
    index: &'a RunIndex,
    frame: usize,
    left: &'a image::RgbImage,
    saliency: &'a crate::plan::saliency::Saliency,
    predicted: [f32; 2],
}

/// The overlay (`--overlay`) and the video panel (`--video`, opened on the first) of one predicted frame.
fn draw(o: &Options, map: &TopicMap, d: &Drawn, overlays: &mut Vec<crate::viz::Overlay>, video: &mut Option<crate::viz::video::Video>) -> Result<()> {
    use crate::viz::video::{Panel, Video, panel_size};
    let f = &d.index.frames[d.frame];
    let [s, m] = d.predicted;
    let size = (d.left.width() as usize, d.left.height() as usize);
    let shown = crate::viz::shown(d.left.as_raw(), size, d.saliency);
    let steer = (crate::viz::steer_norm(&map.steering, f.steering as f64), crate::viz::steer_norm(&map.steering, s as f64));
    let (rs, rm, ps, pm) = (map.steering.unscale(f.steering as f64), map.motor.unscale(f.motor as f64), map.steering.unscale(s as f64), map.motor.unscale(m as f64));
    if o.overlay {
        let text = format!("recorded steering {rs:.2} motor {rm:.2} | predicted steering {ps:.2} motor {pm:.2}");
        overlays.push(crate::viz::frame_overlay(f.t_ns, &shown, size, steer, &text));
    }
    if let Some(path) = &o.video {
        if video.is_none() {
            let (pw, ph, _) = panel_size(size);
            *video = Some(Video::create(path, (pw, ph))?);
        }
        let text = format!("steering rec {rs:.2} pred {ps:.2}   motor rec {rm:.2} pred {pm:.2}");
        let t = (f.t_ns - d.index.frames[0].t_ns) as f64 / 1e9;
        let panel = Panel { camera: d.left.as_raw(), overlay: &shown, size, steer: (Some(steer.0), steer.1), time_s: t, text };
        video.as_mut().expect("created").push(f.t_ns, &crate::viz::video::draw(&panel)?)?;
    }
    Ok(())
}

/// Runs the checkpoint over every frame of one recording.
pub fn predict(o: &Options) -> Result<Report> {
    let (net, meta) = checkpoint::load(&o.checkpoint, &o.engine.device())?;
    let map = match &o.topics {
        Some(p) => TopicMap::load(p)?,
        None => crate::checkpoint::topics(&o.checkpoint, &meta)?,
    };
    let cfg = crate::checkpoint::experiment(&o.checkpoint)?.map_or_else(DataConfig::default, |e| e.data);
    if !o.data.is_file() && !crate::runs::recording::is_bag(&o.data) {
        bail!("{}: not a recording (give one .mcap file or a rosbag2 bag folder)", o.data.display());
    }
    let index = RunIndex::build(&o.data, &map, &cfg)?;
    let mut reader = RecordingReader::open(&index.scans, 4)?;
    let drawn = o.overlay || o.video.is_some();
    if drawn && !matches!(o.engine, Engine::Plan { .. }) {
        bail!("--overlay and --video draw the saliency of drive's inference plan: use --device flex");
    }
    let mut video: Option<crate::viz::video::Video> = None;
    let mut runner = WindowRunner::new(&net, &o.engine)?;
    let mut overlays = Vec::new();
    let max_gap = (cfg.max_gap_s * 1e9) as u64;
    let pb = progress_bar(o.progress, index.frames.len());
    let (mut predictions, mut skipped) = (Vec::new(), Vec::new());
    let mut chain_start = 0;
    for (i, f) in index.frames.iter().enumerate() {
        pb.inc(1);
        if i > 0 && f.t_ns - index.frames[i - 1].t_ns > max_gap {
            chain_start = i; // a gap: no window spans it
        }
        let Some(inputs) = index.inputs_among(chain_start, i) else { continue };
        let Some(steps) = runner.run(&index, &mut reader, &inputs, &mut skipped) else { continue };
        let [s, m] = steps[0];
        if drawn {
            let sal = runner.saliency(&index, &mut reader, inputs[FRAMES - 1]).context("the saliency of a predicted frame")?;
            let (left, _) = frame_images(&index, &mut reader, i)?;
            let at = Drawn { index: &index, frame: i, left: &left, saliency: &sal, predicted: [s, m] };
            draw(o, &map, &at, &mut overlays, &mut video)?;
        }
        predictions.push(Prediction {
            frame: i as u32,
            frames: inputs.to_vec(),
            log_time_ns: f.t_ns,
            steering: map.steering.unscale(s as f64),
            motor: map.motor.unscale(m as f64),
            recorded_steering: map.steering.unscale(f.steering as f64),
            recorded_motor: map.motor.unscale(f.motor as f64),
            steps: steps.to_vec(),
        });
        runner.forget_before(inputs[0]);
    }
    pb.finish_and_clear();
    if let Some(v) = video {
        v.finish((cfg.step_s * 1e9) as u64)?;
    }
    if predictions.is_empty() {
        bail!(
            "{}: no frame has the {} earlier frames a window needs ({} stereo frames{}); see `drive inspect {}`",
            o.data.display(),
            cfg.frames_in - 1,
            index.frames.len(),
            if skipped.is_empty() { String::new() } else { format!(", {} unreadable", skipped.len()) },
            o.data.display()
        );
    }
    Ok(Report {
        checkpoint: o.checkpoint.clone(),
        net: meta.model.kind.name().into(),
        recording: o.data.clone(),
        streaming: matches!(net, crate::models::Net::Frfcn(_)),
        stereo_frames: index.frames.len(),
        predicted_frames: predictions.len(),
        skipped,
        topics: map,
        predictions,
        index: Some(index),
        overlays,
    })
}

fn progress_bar(on: bool, len: usize) -> ProgressBar {
    if !on {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::new(len as u64);
    pb.set_style(ProgressStyle::with_template("predicting [{bar:25}] {pos}/{len} frames eta {eta}").expect("valid template").progress_chars("=> "));
    pb
}

/// A net on windows of a recording's frames, named by index: each frame's
/// work (F-RFCN's embedding, or the planes the other nets take) done once
/// and kept while later windows may use it.
enum WindowRunner {
    /// `last`: the frame whose CNN pass the plan's buffers hold.
    Embed { plan: Plan, done: HashMap<u32, [f32; EMBED]>, last: Option<u32> },
    Planes { run: Box<dyn FnMut(&[&[f32]]) -> Result<[[f32; 2]; STEPS]>>, done: HashMap<u32, Vec<f32>> },
    /// The plan on whole windows (kept apart from `Planes` for its saliency).
    Window { plan: Plan, done: HashMap<u32, Vec<f32>> },
}

impl WindowRunner {
    fn new(net: &Net, engine: &Engine) -> Result<Self> {
        Ok(match engine {
            Engine::Plan { threads } => {
                let plan = Plan::new(net, *threads)?;
                if plan.kind() == ModelKind::Frfcn {
                    WindowRunner::Embed { plan, done: HashMap::new(), last: None }
                } else {
                    WindowRunner::Window { plan, done: HashMap::new() }
                }
            }
            Engine::Burn(device) => {
                let (net, device) = (net.valid(), device.clone());
                let run = move |f: &[&[f32]]| -> Result<[[f32; 2]; STEPS]> {
                    let flat: Vec<f32> = f.iter().flat_map(|p| p.iter().copied()).collect();
                    let x = Tensor::<4>::from_data(TensorData::new(flat, [1, CHANNELS, HEIGHT, WIDTH]), &device);
                    let v = net.forward(x).into_data().try_to_vec::<f32>().map_err(|e| anyhow::anyhow!("reading the prediction: {e:?}"))?;
                    Ok(std::array::from_fn(|k| [v[2 * k], v[2 * k + 1]]))
                };
                WindowRunner::Planes { run: Box::new(run), done: HashMap::new() }
            }
        })
    }

    /// The twelve steps from the window of frames `inputs`, or `None`
    /// when one of its frames cannot be read (said once in `skipped`).
    fn run(&mut self, index: &RunIndex, reader: &mut RecordingReader, inputs: &[u32; FRAMES], skipped: &mut Vec<String>) -> Option<[[f32; 2]; STEPS]> {
        let lut = pixel_lut();
        let mut planes = |i: u32, skipped: &mut Vec<String>| -> Option<Vec<f32>> {
            match frame_images(index, reader, i as usize) {
                Ok((l, r)) => Some(stereo_planes(&lut, l, r)),
                Err(e) => {
                    let msg = format!("frame {i} (t = {} ns): {e:#}", index.frames[i as usize].t_ns);
                    if !skipped.contains(&msg) {
                        skipped.push(msg);
                    }
                    None
                }
            }
        };
        match self {
            WindowRunner::Embed { plan, done, last } => {
                for &i in inputs {
                    if !done.contains_key(&i) {
                        let x = planes(i, skipped)?;
                        done.insert(i, plan.embed(&x));
                        *last = Some(i);
                    }
                }
                let emb: Vec<[f32; EMBED]> = inputs.iter().map(|i| done[i]).collect();
                Some(plan.predict(&emb))
            }
            WindowRunner::Window { plan, done } => {
                for &i in inputs {
                    if !done.contains_key(&i) {
                        done.insert(i, planes(i, skipped)?);
                    }
                }
                let frames: Vec<&[f32]> = inputs.iter().map(|i| done[i].as_slice()).collect();
                Some(plan.forward_frames(&frames))
            }
            WindowRunner::Planes { run, done } => {
                for &i in inputs {
                    if !done.contains_key(&i) {
                        let x = planes(i, skipped)?;
                        done.insert(i, x);
                    }
                }
                let frames: Vec<&[f32]> = inputs.iter().map(|i| done[i].as_slice()).collect();
                match run(&frames) {
                    Ok(steps) => Some(steps),
                    Err(e) => {
                        skipped.push(format!("window ending at frame {}: {e:#}", inputs[FRAMES - 1]));
                        None
                    }
                }
            }
        }
    }

    /// Drops the work of frames before `first`: no later window reaches back that far.
    fn forget_before(&mut self, first: u32) {
        match self {
            WindowRunner::Embed { done, .. } => done.retain(|&i, _| i >= first),
            WindowRunner::Planes { done, .. } | WindowRunner::Window { done, .. } => done.retain(|&i, _| i >= first),
        }
    }

    /// The saliency of the window just run (F-RFCN: of its newest frame,
    /// `newest`, whose CNN pass is run again if another frame's came after it).
    fn saliency(&mut self, index: &RunIndex, reader: &mut RecordingReader, newest: u32) -> Result<crate::plan::saliency::Saliency> {
        match self {
            WindowRunner::Window { plan, .. } => Ok(plan.saliency()),
            WindowRunner::Embed { plan, last, .. } => {
                if *last != Some(newest) {
                    let (l, r) = frame_images(index, reader, newest as usize)?;
                    plan.embed(&stereo_planes(&pixel_lut(), l, r));
                    *last = Some(newest);
                }
                Ok(plan.saliency())
            }
            WindowRunner::Planes { .. } => bail!("saliency needs drive's inference plan (--device flex)"),
        }
    }
}

fn frame_images(index: &RunIndex, reader: &mut RecordingReader, i: usize) -> Result<(image::RgbImage, image::RgbImage)> {
    let f = &index.frames[i];
    let left = decode::image(index.left_decoder, &reader.fetch(f.left)?).context("left camera")?.0;
    let right = decode::image(index.right_decoder, &reader.fetch(f.right)?).context("right camera")?.0;
    Ok((left, right))
}

/// Writes the recording's camera and control topics and the predictions to
/// `out` (a temporary sibling, renamed when complete).
pub fn write_mcap(report: &Report, out: &Path) -> Result<()> {
    let parent = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    if !parent.is_dir() {
        bail!("{}: the folder {} does not exist", out.display(), parent.display());
    }
    let name = out.file_name().with_context(|| format!("{} has no file name", out.display()))?;
    let tmp = parent.join(format!(".{}.tmp-{}", name.to_string_lossy(), std::process::id()));
    let written = write_to(report, &tmp);
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    std::fs::rename(&tmp, out).with_context(|| format!("renaming {} to {}", tmp.display(), out.display()))
}

/// The topics of the recording that the output copies: the topic map's.
fn kept_topics(map: &TopicMap) -> Vec<&str> {
    [Some(&map.left.topic), Some(&map.right.topic), Some(&map.steering.topic), Some(&map.motor.topic)]
        .into_iter()
        .chain([map.state.as_ref().map(|s| &s.topic), map.imu.as_ref().map(|t| &t.topic), map.wheel_speed.as_ref().map(|t| &t.topic)])
        .flatten()
        .map(String::as_str)
        .collect()
}

/// The output MCAP as it is written: the recording's messages in log-time
/// order, each prediction slotted in before the first message after it.
struct PredictionWriter<'a> {
    w: Writer<BufWriter<File>>,
    preds: &'a [Prediction],
    overlays: &'a [crate::viz::Overlay],
    /// The overlay image's and the annotations' channels, with `overlays`.
    overlay_ch: Option<(u16, u16)>,
    next: usize,
    seq: u32,
    steer_ch: u16,
    motor_ch: u16,
    /// The recording's channels, re-declared as they are first met (by
    /// topic: each file of a bag folder declares its own channel ids).
    channels: HashMap<String, u16>,
}

impl<'a> PredictionWriter<'a> {
    fn start(report: &'a Report, profile: &str, tmp: &Path) -> Result<Self> {
        let file = File::create(tmp).with_context(|| format!("creating {}", tmp.display()))?;
        let mut w = WriteOptions::new()
            .profile(profile)
            .library(concat!("drive ", env!("CARGO_PKG_VERSION"), " predict"))
            .compression(Some(Compression::Zstd))
            .chunk_size(Some(256 << 10))
            .create(BufWriter::new(file))
            .context("starting the MCAP writer")?;
        let float = w.add_schema(msgs::FLOAT32, "ros2msg", msgs::FLOAT32_SCHEMA.as_bytes())?;
        let steer_ch = w.add_channel(float, STEERING_TOPIC, "cdr", &BTreeMap::new())?;
        let motor_ch = w.add_channel(float, MOTOR_TOPIC, "cdr", &BTreeMap::new())?;
        let map = &report.topics;
        w.write_metadata(&Metadata {
            name: "drive.predict".into(),
            metadata: BTreeMap::from([
                ("checkpoint".into(), report.checkpoint.display().to_string()),
                ("net".into(), report.net.clone()),
                ("recording".into(), report.recording.display().to_string()),
                ("steering".into(), serde_json::to_string(&map.steering)?),
                ("motor".into(), serde_json::to_string(&map.motor)?),
            ]),
        })?;
        let overlay_ch = if report.overlays.is_empty() {
            None
        } else {
            let img = w.add_schema(msgs::COMPRESSED_IMAGE, "ros2msg", msgs::COMPRESSED_IMAGE_SCHEMA.as_bytes())?;
            let ann = w.add_schema(annotations::IMAGE_ANNOTATIONS, "ros2msg", annotations::IMAGE_ANNOTATIONS_SCHEMA.as_bytes())?;
            Some((w.add_channel(img, OVERLAY_TOPIC, "cdr", &BTreeMap::new())?, w.add_channel(ann, ANNOTATIONS_TOPIC, "cdr", &BTreeMap::new())?))
        };
        Ok(Self { w, preds: &report.predictions, overlays: &report.overlays, overlay_ch, next: 0, seq: 0, steer_ch, motor_ch, channels: HashMap::new() })
    }

    /// Every prediction logged at or before `until`.
    fn predictions_until(&mut self, until: u64) -> Result<()> {
        while self.next < self.preds.len() && self.preds[self.next].log_time_ns <= until {
            let p = &self.preds[self.next];
            for (ch, v) in [(self.steer_ch, p.steering), (self.motor_ch, p.motor)] {
                self.seq += 1;
                let h = MessageHeader { channel_id: ch, sequence: self.seq, log_time: p.log_time_ns, publish_time: p.log_time_ns };
                self.w.write_to_known_channel(&h, &msgs::encode_f32(v as f32))?;
            }
            if let (Some((img, ann)), Some(o)) = (self.overlay_ch, self.overlays.get(self.next)) {
                let header = msgs::Header { stamp: msgs::Time::from_nanos(o.stamp_ns), frame_id: "drive_overlay".into() };
                let jpeg = msgs::CompressedImage { header, format: "jpeg".into(), data: &o.jpeg }.encode();
                for (ch, data) in [(img, jpeg.as_slice()), (ann, o.annotations.as_slice())] {
                    self.seq += 1;
                    let h = MessageHeader { channel_id: ch, sequence: self.seq, log_time: p.log_time_ns, publish_time: p.log_time_ns };
                    self.w.write_to_known_channel(&h, data)?;
                }
            }
            self.next += 1;
        }
        Ok(())
    }

    /// One message of the recording, unchanged, after the predictions before it.
    fn copy(&mut self, m: &mcap_read::ScannedMessage) -> Result<()> {
        let id = match self.channels.get(&m.channel.topic) {
            Some(id) => *id,
            None => {
                let schema = match &m.channel.schema {
                    Some(s) => self.w.add_schema(&s.name, &s.encoding, &s.data)?,
                    None => 0,
                };
                let id = self.w.add_channel(schema, &m.channel.topic, &m.channel.message_encoding, &BTreeMap::new())?;
                self.channels.insert(m.channel.topic.clone(), id);
                id
            }
        };
        self.predictions_until(m.log_time)?;
        self.seq += 1;
        let h = MessageHeader { channel_id: id, sequence: self.seq, log_time: m.log_time, publish_time: m.log_time };
        self.w.write_to_known_channel(&h, m.data)?;
        Ok(())
    }

    fn finish(mut self, tmp: &Path) -> Result<()> {
        self.predictions_until(u64::MAX)?;
        self.w.finish().with_context(|| format!("finishing {}", tmp.display()))?;
        let file = self.w.into_inner().into_inner().map_err(|e| e.into_error());
        file.and_then(|f| f.sync_all()).with_context(|| format!("writing {}", tmp.display()))
    }
}

fn write_to(report: &Report, tmp: &Path) -> Result<()> {
    let index = report.index.as_ref().context("the report has no recording index")?;
    let keep = kept_topics(&report.topics);
    let profile = index.scans.iter().map(|s| s.profile.as_str()).find(|p| !p.is_empty()).unwrap_or("ros2");
    let mut pw = PredictionWriter::start(report, profile, tmp)?;
    let mut failed: Option<anyhow::Error> = None;
    for file in &index.files {
        mcap_read::scan(file, |m| {
            if failed.is_none() && keep.contains(&m.channel.topic.as_str()) {
                failed = pw.copy(m).err();
            }
        })?;
    }
    if let Some(e) = failed {
        return Err(e.context(format!("writing {}", tmp.display())));
    }
    pw.finish(tmp)
}
