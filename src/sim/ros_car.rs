//! `drive sim --ros`: the built-in world as a ROS 2 car. Each 30 Hz tick,
//! in wall-clock real time, it publishes the rendered stereo JPEGs as
//! sensor_msgs/CompressedImage on the topic map's camera topics and steers
//! with the latest command that arrived on the map's command topics, so
//! that `drive pilot` in another process closes the loop across the real
//! middleware, its latency included.

use std::time::{Duration, Instant, SystemTime};

use anyhow::Result;
use ros2_client::{Publisher, Subscription};

use super::car::Car;
use super::closed_loop::{Frames, Policy};
use super::track::Track;
use crate::ros::dds::msgs::{AckermannDriveStamped, CompressedImage, Float32, Header, Time};
use crate::ros::dds::{Graph, command_qos, sensor_qos, topic};
use crate::topics::{ControlTopic, TopicMap};

enum Commands {
    Ackermann { sub: Subscription<AckermannDriveStamped>, steering: String, motor: String },
    Floats { steering: Subscription<Float32>, motor: Subscription<Float32> },
}

pub struct RosCar {
    _node: ros2_client::Node,
    cams: [Publisher<CompressedImage>; 2],
    commands: Commands,
    map: TopicMap,
    /// The wall-clock instant of the current tick, advanced by 1/30 s each.
    next_tick: Option<Instant>,
    steering: Option<f32>,
    motor: Option<f32>,
    /// Commands that arrived before this (a reset) are for the car as it was.
    fresh_after: Instant,
    /// How long the car waits after a reset so that the pilot, seeing no
    /// frames for longer than its gap limit, forgets the frames before it.
    settle: Duration,
    pub frames_sent: usize,
    pub commands_received: usize,
}

impl RosCar {
    pub fn new(graph: &Graph, map: TopicMap, max_gap_s: f64) -> Result<Self> {
        let mut node = graph.node("drive_sim_car")?;
        let cam = |node: &mut ros2_client::Node, name: &str| -> Result<Publisher<CompressedImage>> {
            let t = topic(node, name, crate::ros::msgs::COMPRESSED_IMAGE, &sensor_qos())?;
            node.create_publisher(&t, Some(sensor_qos())).map_err(|e| anyhow::anyhow!("publisher on {name}: {e:?}"))
        };
        let cams = [cam(&mut node, &map.left.topic)?, cam(&mut node, &map.right.topic)?];
        let (s, m) = (&map.steering, &map.motor);
        let commands = if s.topic == m.topic {
            let t = topic(&node, &s.topic, crate::ros::msgs::ACKERMANN, &command_qos())?;
            let field = |f: &str| f.strip_prefix("drive.").unwrap_or(f).to_string();
            Commands::Ackermann { sub: node.create_subscription(&t, None).map_err(|e| anyhow::anyhow!("subscribing to {}: {e:?}", s.topic))?, steering: field(&s.field), motor: field(&m.field) }
        } else {
            let sub = |node: &mut ros2_client::Node, name: &str| -> Result<Subscription<Float32>> {
                let t = topic(node, name, crate::ros::msgs::FLOAT32, &command_qos())?;
                node.create_subscription(&t, None).map_err(|e| anyhow::anyhow!("subscribing to {name}: {e:?}"))
            };
            Commands::Floats { steering: sub(&mut node, &s.topic)?, motor: sub(&mut node, &m.topic)? }
        };
        let settle = Duration::from_secs_f64(max_gap_s + 0.2);
        Ok(Self { _node: node, cams, commands, map, next_tick: None, steering: None, motor: None, fresh_after: Instant::now(), settle, frames_sent: 0, commands_received: 0 })
    }

    /// The latest commands that arrived, as the car's 0..99 commands.
    fn drain(&mut self) {
        let to_cmd = |c: &ControlTopic, v: f32| (crate::facts::COMMAND_MAX as f64 * (v as f64 - c.min) / (c.max - c.min)) as f32;
        let fresh = Instant::now() > self.fresh_after;
        let (s, m) = (&self.map.steering, &self.map.motor);
        match &self.commands {
            Commands::Ackermann { sub, steering, motor } => {
                while let Ok(Some((mut c, _))) = sub.take() {
                    self.commands_received += 1;
                    if fresh {
                        let (a, b) = (*c.drive.field_mut(steering).unwrap_or(&mut 0.0), *c.drive.field_mut(motor).unwrap_or(&mut 0.0));
                        (self.steering, self.motor) = (Some(to_cmd(s, a)), Some(to_cmd(m, b)));
                    }
                }
            }
            Commands::Floats { steering, motor } => {
                while let Ok(Some((c, _))) = steering.take() {
                    self.commands_received += 1;
                    if fresh {
                        self.steering = Some(to_cmd(s, c.data));
                    }
                }
                while let Ok(Some((c, _))) = motor.take() {
                    if fresh {
                        self.motor = Some(to_cmd(m, c.data));
                    }
                }
            }
        }
    }
}

impl Policy for RosCar {
    fn name(&self) -> String {
        "ros".into()
    }

    fn looks(&self, _k: u64) -> bool {
        true
    }

    fn act(&mut self, _k: u64, _car: &Car, _track: &Track, frames: Option<&Frames>) -> Result<Option<(f32, f32)>> {
        // Real time: this tick is 1/30 s after the last.
        let due = *self.next_tick.get_or_insert_with(Instant::now);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        self.next_tick = Some(due + Duration::from_nanos(1_000_000_000 / 30));
        self.drain();
        if let Some(f) = frames {
            let now = SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).unwrap_or_default().as_nanos() as u64;
            for (p, jpeg) in self.cams.iter().zip(&f.jpeg) {
                let header = Header { stamp: Time::from_nanos(now), frame_id: "camera".into() };
                if let Err(e) = p.publish(CompressedImage { header, format: "jpeg".into(), data: jpeg.clone() }) {
                    eprintln!("drive sim --ros: publishing a frame failed: {e:?}");
                }
            }
            self.frames_sent += 1;
        }
        Ok(self.steering.zip(self.motor))
    }

    fn reset(&mut self) {
        // The car stands still and the cameras are quiet long enough for the
        // pilot to start over; commands sent meanwhile are for the old place.
        (self.steering, self.motor) = (None, None);
        if self.next_tick.is_some() {
            std::thread::sleep(self.settle);
            self.next_tick = None;
        }
        self.drain();
        self.fresh_after = Instant::now();
        (self.steering, self.motor) = (None, None);
    }
}
