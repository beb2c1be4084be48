use std::net::IpAddr;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Result, bail};
use drive::device::DeviceKind;
use drive::ros::dds::pilot::{ImageType, ScalarType};
use drive::ros::dds::{self, Graph};

/// Where on the ROS 2 graph: the flags `drive pilot` and `drive replay` share.
#[derive(clap::Args, Debug)]
pub(crate) struct GraphFlags {
    /// ROS domain [default: $ROS_DOMAIN_ID, else 0].
    #[arg(long, value_name = "N")]
    domain: Option<u16>,
    /// Only this network interface (a name such as `lo` or `eth0`, or one of its addresses)
    /// carries DDS traffic; repeat for several. `lo` keeps everything on this machine
    /// [default: every interface, as ROS 2 does].
    #[arg(long = "dds-interface", alias = "interface", value_name = "NAME|ADDR")]
    interfaces: Vec<String>,
}

impl GraphFlags {
    pub(crate) fn graph(&self) -> Result<Graph> {
        let mut addrs = Vec::new();
        for i in &self.interfaces {
            match i.parse::<IpAddr>() {
                Ok(a) => addrs.push(a),
                Err(_) => {
                    let found = interface_addrs(i);
                    if found.is_empty() {
                        bail!("--dds-interface {i}: no such network interface with an IPv4 address (see `ip addr`)");
                    }
                    addrs.extend(found);
                }
            }
        }
        Ok(Graph { domain: match self.domain { Some(d) => d, None => dds::domain_from_env()? }, interfaces: addrs })
    }
}

/// The IPv4 addresses of the interface called `name` (getifaddrs).
fn interface_addrs(name: &str) -> Vec<IpAddr> {
    let mut out = Vec::new();
    let mut list: *mut libc::ifaddrs = std::ptr::null_mut();
    // SAFETY: getifaddrs fills `list` with a linked list we only read, then free once.
    unsafe {
        if libc::getifaddrs(&mut list) != 0 {
            return out;
        }
        let mut p = list;
        while !p.is_null() {
            let ifa = &*p;
            let is = !ifa.ifa_name.is_null() && std::ffi::CStr::from_ptr(ifa.ifa_name).to_str() == Ok(name);
            if is && !ifa.ifa_addr.is_null() && (*ifa.ifa_addr).sa_family as i32 == libc::AF_INET {
                let sin = &*(ifa.ifa_addr as *const libc::sockaddr_in);
                out.push(IpAddr::V4(std::net::Ipv4Addr::from(u32::from_be(sin.sin_addr.s_addr))));
            }
            p = ifa.ifa_next;
        }
        libc::freeifaddrs(list);
    }
    out
}

#[derive(clap::Args, Debug)]
#[command(after_help = "A ROS 2 node (drive_pilot) over DDS, no ROS installation needed. It subscribes to the \
topic map's two camera topics (sensor_msgs/CompressedImage on .../compressed topics, else sensor_msgs/Image; \
best effort, so reliable cameras match too), pairs them by header stamp as training did, and publishes the \
net's step-0 command on the map's command topics in its units: one ackermann_msgs/AckermannDriveStamped when \
steering and motor are drive.* fields of one topic, else one std_msgs/Float32 per control. All twelve steps \
go to /drive/steps (std_msgs/Float32MultiArray, 12 x [steering, motor] in the map's units) and the time from \
a frame pair's arrival to its command to /drive/latency_ms (std_msgs/Float32).\n\n\
Safety: no new frame pair for --stale-ms publishes a stop (the map's neutral steering and motor, else \
mid-range steering and the motor's min) and says so; --max-speed caps the motor; while the map's intervention \
topic (else its state topic: modes in `driving` are a person's) says a person drives, nothing is published; \
3 frame pairs in a row that do not decode publish a stop; SIGINT and SIGTERM publish a stop, then exit. \
The node runs the net on one thread unless --threads says otherwise (it shares the cores with the camera \
driver and DDS). Try it without a car: drive replay RUN.mcap --topics LEFT,RIGHT in another shell.")]
pub struct Args {
    /// The trained checkpoint.
    #[arg(long, value_name = "DIR")]
    checkpoint: PathBuf,
    /// Topic map of the car [default: the one the checkpoint was trained with].
    #[arg(long, value_name = "TOML")]
    topics: Option<PathBuf>,
    #[command(flatten)]
    graph: GraphFlags,
    /// Publish a stop when no new frame pair came for this long.
    #[arg(long, default_value_t = 300, value_name = "MS")]
    stale_ms: u64,
    /// Cap the motor command at this value, in the topic map's units.
    #[arg(long, value_name = "V")]
    max_speed: Option<f64>,
    /// The camera topics' message type [default: compressed for topics ending in /compressed, else raw].
    #[arg(long, value_enum)]
    image_type: Option<ImageType>,
    /// The std_msgs type of the intervention (default Bool) or state (default UInt8) topic.
    #[arg(long, value_enum)]
    person_type: Option<ScalarType>,
    /// Print the run's counts as JSON when the node stops.
    #[arg(long)]
    json: bool,
}

pub fn execute(a: Args, device: DeviceKind, threads: usize) -> Result<()> {
    if a.stale_ms == 0 {
        bail!("--stale-ms must be at least 1");
    }
    let engine = drive::pilot::Engine::for_device(device, threads);
    let (net, meta) = drive::checkpoint::load(&a.checkpoint, &engine.device())?;
    let mut map = match &a.topics {
        Some(p) => drive::topics::TopicMap::load(p)?,
        None => drive::checkpoint::topics(&a.checkpoint, &meta)?,
    };
    // Checkpoints saved before maps had `neutral` carry the built-in map
    // without it: its car stops at 49, not at its motor's min (full reverse).
    let builtin = drive::topics::TopicMap::default();
    for (c, b) in [(&mut map.steering, &builtin.steering), (&mut map.motor, &builtin.motor)] {
        if c.neutral.is_none() && (c.topic.as_str(), c.field.as_str(), c.min, c.max) == (b.topic.as_str(), b.field.as_str(), b.min, b.max) {
            c.neutral = b.neutral;
        }
    }
    let (s, m) = (&map.steering, &map.motor);
    eprintln!(
        "drive pilot: a stop is steering {} and motor {}{}",
        s.neutral.unwrap_or_else(|| s.unscale(0.5)),
        m.neutral.unwrap_or(m.min),
        if m.neutral.is_none() { " (the motor's min: set `neutral` under [motor] in the topic map if the car stops elsewhere)" } else { " (the map's neutral)" }
    );
    let mut pilot = drive::pilot::Pilot::new(&net, map.clone(), &engine)?;
    let data = drive::checkpoint::experiment(&a.checkpoint)?.map(|e| e.data).unwrap_or_default();
    pilot.set_step(data.step_s, data.max_gap_s);
    let o = dds::pilot::Options {
        graph: a.graph.graph()?,
        map,
        image_type: a.image_type,
        stale: Duration::from_millis(a.stale_ms),
        max_speed: a.max_speed,
        max_stereo_offset: data.max_stereo_offset,
        person_type: a.person_type,
        progress: true,
    };
    let stop = super::train::interrupt_flag_quiet();
    let r = dds::pilot::run(pilot, o, stop)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    }
    eprintln!(
        "drive pilot: {} left and {} right images ({} left lost), {} pairs ({} unpaired), {} commands, {} stops, {} bad frames, {} commands held while a person drove; latency p50 {}, p99 {}",
        r.left_images,
        r.right_images,
        r.frames_lost,
        r.pairs,
        r.unpaired,
        r.commands,
        r.stops,
        r.bad_frames,
        r.held_for_person,
        r.median_latency_ms.map_or("-".into(), |m| format!("{m:.1} ms")),
        r.p99_latency_ms.map_or("-".into(), |m| format!("{m:.1} ms"))
    );
    Ok(())
}
