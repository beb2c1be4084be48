//! A car's control loop on `drive::pilot`, with a recording standing in for
//! the cameras: every third stereo frame (10 FPS) goes in as JPEG bytes, and
//! once six are in, each frame gives the command to send, in the topic
//! map's units.
//!
//! cargo run --release --example pilot_mcap -- models/frfcn data-fixtures/run-000-day-ccw.mcap

use anyhow::{Context, Result};
use drive::pilot::{Engine, Pilot};
use drive::ros::msgs::CompressedImage;

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [checkpoint, recording] = &args[..] else { anyhow::bail!("usage: pilot_mcap CHECKPOINT RUN.mcap") };
    let mut pilot = Pilot::load(checkpoint.as_ref(), &Engine::all_cores())?;
    let (left_topic, right_topic) = (pilot.topics().left.topic.clone(), pilot.topics().right.topic.clone());
    let bytes = std::fs::read(recording).with_context(|| format!("reading {recording}"))?;
    let (mut left, mut frame, mut t0) = (None, 0u64, None);
    for msg in mcap::MessageStream::new(&bytes)? {
        let msg = msg?;
        let t = (msg.log_time - *t0.get_or_insert(msg.log_time)) as f64 / 1e9;
        let jpeg = || CompressedImage::decode(&msg.data).map(|m| m.data.to_vec());
        if msg.channel.topic == left_topic {
            left = Some(jpeg()?);
        } else if msg.channel.topic == right_topic {
            let Some(l) = left.take() else { continue };
            frame += 1;
            if frame % 3 != 1 {
                continue; // the nets see 10 FPS: every third 30 Hz frame
            }
            if let Some(cmd) = pilot.push_jpeg(&l, &jpeg()?)? {
                println!("{t:6.2} s: steering {:5.1} motor {:5.1}", cmd.steering, cmd.motor);
            }
        }
    }
    Ok(())
}
