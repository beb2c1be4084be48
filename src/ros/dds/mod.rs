//! drive on a ROS 2 graph with no ROS installed: DDS (RTPS over UDP)
//! through the pure-Rust `ros2-client`/RustDDS stack. `pilot` is the node
//! that drives a car from its cameras; `replay` plays a recording into the
//! graph as `ros2 bag play` does, so the node can be tried on a bench.

pub mod msgs;
pub mod pairing;
pub mod pilot;
pub mod replay;

use std::net::IpAddr;

use anyhow::{Context as _, Result};
use ros2_client::dds::rustdds::DomainParticipantBuilder;
use ros2_client::{Context, MessageTypeName, Name, Node, NodeName, NodeOptions, QosProfile};

/// Where the node joins the graph.
#[derive(Clone, Debug, Default)]
pub struct Graph {
    /// The ROS domain (`ROS_DOMAIN_ID`).
    pub domain: u16,
    /// Only these local addresses carry the traffic (multicast joins and the
    /// locators announced); empty: every interface, as ROS 2's default.
    pub interfaces: Vec<IpAddr>,
}

impl Graph {
    /// A ROS 2 node named `name` on this graph.
    pub fn node(&self, name: &str) -> Result<Node> {
        Ok(self.join(name)?.1)
    }

    /// A ROS 2 node named `name` on this graph, with its context (for what discovery found).
    pub fn join(&self, name: &str) -> Result<(Context, Node)> {
        let mut b = DomainParticipantBuilder::new(self.domain);
        if !self.interfaces.is_empty() {
            b = b.with_only_networks(self.interfaces.iter().copied());
        }
        let participant = b.build().with_context(|| format!("joining DDS domain {}", self.domain))?;
        let ctx = Context::from_domain_participant(participant).context("starting the ROS 2 context")?;
        let opts = NodeOptions::new().enable_rosout(false).start_parameter_services(false);
        let node = ctx
            .new_node(NodeName::new("/", name).map_err(|e| anyhow::anyhow!("node name {name}: {e:?}"))?, opts)
            .map_err(|e| anyhow::anyhow!("creating node {name}: {e:?}"))?;
        Ok((ctx, node))
    }
}

/// `ROS_DOMAIN_ID` as ROS 2 reads it (0 when unset).
pub fn domain_from_env() -> Result<u16> {
    match std::env::var("ROS_DOMAIN_ID") {
        Ok(v) if !v.trim().is_empty() => v.trim().parse().with_context(|| format!("ROS_DOMAIN_ID={v} is not a domain number")),
        _ => Ok(0),
    }
}

/// What discovery knows of a ROS 2 topic on the graph: the DDS type names
/// its publishers and subscribers declared (empty: nobody has it).
pub fn types_on_graph(ctx: &Context, ros_topic: &str) -> Vec<String> {
    let dds = format!("rt{ros_topic}");
    let mut v: Vec<String> = ctx.discovered_topics().into_iter().filter(|t| t.name == dds || t.name == ros_topic).map(|t| t.type_name).collect();
    v.sort();
    v.dedup();
    v
}

/// A ROS 2 type name `pkg/msg/Type` (or `pkg/Type`) as DDS names it.
pub fn type_name(ros: &str) -> Result<MessageTypeName> {
    let parts: Vec<&str> = ros.split('/').collect();
    match parts.as_slice() {
        [pkg, "msg", ty] | [pkg, ty] if !pkg.is_empty() && !ty.is_empty() => Ok(MessageTypeName::new(pkg, ty)),
        _ => anyhow::bail!("'{ros}' is not a ROS 2 message type (pkg/msg/Type)"),
    }
}

/// A topic of `ros_type` on `node`.
pub fn topic(node: &Node, name: &str, ros_type: &str, qos: &QosProfile) -> Result<ros2_client::dds::rustdds::Topic> {
    let n = Name::parse(name).map_err(|e| anyhow::anyhow!("topic name {name}: {e:?}"))?;
    node.create_topic(&n, type_name(ros_type)?, qos).map_err(|e| anyhow::anyhow!("topic {name} ({ros_type}): {e:?}"))
}

/// What camera drivers publish with: best effort, keep last. A best-effort
/// reader also matches reliable writers, so this takes both.
pub fn sensor_qos() -> QosProfile {
    use ros2_client::qos::{Durability, History};
    QosProfile::subscription_default().reliability_best_effort().durability(Durability::Volatile).history(History::KeepLast { depth: 5 })
}

/// Commands: reliable, keep last, volatile (ROS 2's default), which every
/// controller's subscription matches.
pub fn command_qos() -> QosProfile {
    use ros2_client::qos::{Durability, History, WhenFull};
    QosProfile::publisher_default().reliability_reliable(WhenFull::DEFAULT).durability(Durability::Volatile).history(History::KeepLast { depth: 10 })
}
