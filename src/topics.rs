//! The topic map: which recorded topic feeds which input, and how each
//! control is scaled into [0, 1]. `configs/topics.toml` is the default and
//! is compiled in, so what `drive synth` writes and what the loader reads
//! by default come from one file.

use std::path::Path;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

pub const DEFAULT_TOML: &str = include_str!("../configs/topics.toml");
/// The built-in topics plus an intervention signal (`drive synth --interventions`).
pub const INTERVENTIONS_TOML: &str = include_str!("../configs/topics-interventions.toml");

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Topic {
    pub topic: String,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControlTopic {
    pub topic: String,
    /// Field of the message holding the value (`data` for std_msgs).
    #[serde(default = "default_field")]
    pub field: String,
    /// Recorded value that maps to 0.
    pub min: f64,
    /// Recorded value that maps to 1.
    pub max: f64,
    /// Motor only: recorded values above this count as moving (segments need
    /// a moving car). Unset: the data config's `min_motor` (scaled units).
    #[serde(default)]
    pub moving_above: Option<f64>,
    /// The value that centres the wheels (steering) or stops the car
    /// (motor), which `drive pilot` publishes when it stops the car.
    /// Unset: mid-range for steering, `min` for motor.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub neutral: Option<f64>,
}

fn default_field() -> String {
    "data".into()
}

impl ControlTopic {
    /// Recorded value -> [0, 1] (not clamped: out-of-range values are reported, not hidden).
    pub fn scale(&self, v: f64) -> f64 {
        (v - self.min) / (self.max - self.min)
    }

    /// [0, 1] -> recorded units: the inverse of [`ControlTopic::scale`].
    pub fn unscale(&self, s: f64) -> f64 {
        self.min + s * (self.max - self.min)
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StateTopic {
    pub topic: String,
    /// Mode values that count as driving.
    pub driving: Vec<i64>,
}

/// Where a recording says that a person took over from the policy: a Bool
/// topic, or a field of any topic drive reads numbers from (a joystick's
/// manual-mode flag, a state topic's mode), with the values that mean "a
/// person is driving now".
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InterventionTopic {
    pub topic: String,
    #[serde(default = "default_field")]
    pub field: String,
    /// Values meaning intervened (a Bool reads as 0 or 1).
    #[serde(default = "default_active")]
    pub active: Vec<f64>,
}

fn default_active() -> Vec<f64> {
    vec![1.0]
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TopicMap {
    pub left: Topic,
    pub right: Topic,
    pub steering: ControlTopic,
    pub motor: ControlTopic,
    pub state: Option<StateTopic>,
    pub imu: Option<Topic>,
    pub wheel_speed: Option<Topic>,
    /// Interventions (optional): `drive inspect` reports them and training can weight the windows around them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub intervention: Option<InterventionTopic>,
}

impl Default for TopicMap {
    fn default() -> Self {
        Self::parse(DEFAULT_TOML, "configs/topics.toml (built in)").expect("the built-in topic map parses")
    }
}

impl TopicMap {
    /// A map without `[right]` is a mono car's: its one camera feeds both
    /// of the net's camera inputs.
    pub fn parse(text: &str, origin: &str) -> Result<Self> {
        let mut table: toml::Table = toml::from_str(text).with_context(|| format!("parsing topic map {origin}"))?;
        if !table.contains_key("right")
            && let Some(left) = table.get("left").cloned()
        {
            table.insert("right".into(), left);
        }
        let map: TopicMap = table.try_into().with_context(|| format!("parsing topic map {origin}"))?;
        for (name, c) in [("steering", &map.steering), ("motor", &map.motor)] {
            if !(c.max - c.min).is_normal() {
                bail!("topic map {origin}: [{name}] min ({}) and max ({}) must differ", c.min, c.max);
            }
        }
        Ok(map)
    }

    /// One camera for both inputs (a mono car).
    pub fn mono(&self) -> bool {
        self.left.topic == self.right.topic
    }

    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading topic map {}", path.display()))?;
        Self::parse(&text, &path.display().to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_map_parses_and_scales_bdd_units() {
        let m = TopicMap::default();
        assert_eq!(m.left.topic, "/camera/left/image_raw/compressed");
        assert_eq!(m.steering.scale(99.0), 1.0);
        assert!((m.steering.scale(49.0) - 49.0 / 99.0).abs() < 1e-12);
        assert_eq!(m.state.unwrap().driving, vec![1]);
    }

    #[test]
    fn a_map_without_a_right_camera_is_mono() {
        let text = DEFAULT_TOML.replace("[right]\ntopic = \"/camera/right/image_raw/compressed\"\n", "");
        assert_ne!(text, DEFAULT_TOML);
        let m = TopicMap::parse(&text, "mono.toml").unwrap();
        assert!(m.mono() && m.right.topic == "/camera/left/image_raw/compressed");
        assert!(!TopicMap::default().mono());
    }

    #[test]
    fn degenerate_scaling_is_rejected() {
        let bad = DEFAULT_TOML.replace("max = 99.0", "max = 0.0");
        let err = TopicMap::parse(&bad, "bad.toml").unwrap_err().to_string();
        assert!(err.contains("bad.toml") && err.contains("must differ"), "{err}");
    }
}
