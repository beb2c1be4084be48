use std::path::PathBuf;

use anyhow::Result;
use drive::ros::dds;

#[derive(clap::Args, Debug)]
#[command(after_help = "Publishes every ROS 2 (CDR) topic of the recording into DDS at its recorded timing, \
as `ros2 bag play` does, byte for byte and with the recorded header stamps: a bench test of `drive pilot` \
or of any ROS 2 node needs no car. Topics recorded as JSON (Foxglove) are skipped, with a note.")]
pub struct Args {
    /// An MCAP file or a rosbag2 bag folder.
    #[arg(value_name = "RECORDING")]
    recording: PathBuf,
    /// Playback speed (2 plays twice as fast).
    #[arg(long, default_value_t = 1.0)]
    rate: f64,
    /// Play again from the start when the recording ends, until Ctrl-C.
    #[arg(long = "loop")]
    repeat: bool,
    /// Only these topics (comma-separated) [default: all].
    #[arg(long, value_delimiter = ',', value_name = "TOPICS")]
    topics: Vec<String>,
    /// Seconds to wait after joining before the first message, so that subscribers have
    /// discovered the topics (DDS takes a few hundred milliseconds).
    #[arg(long, default_value_t = 1.0, value_name = "S")]
    delay: f64,
    #[command(flatten)]
    graph: super::pilot::GraphFlags,
}

pub fn execute(a: Args) -> Result<()> {
    let o = dds::replay::Options { graph: a.graph.graph()?, rate: a.rate, repeat: a.repeat, only: a.topics, delay: a.delay, progress: true };
    let stop = super::train::interrupt_flag_quiet();
    let r = dds::replay::run(&a.recording, &o, &stop)?;
    for s in &r.skipped {
        eprintln!("drive replay: skipped {s}");
    }
    eprintln!("drive replay: {} messages published in {} pass(es)", r.messages, r.passes);
    Ok(())
}
