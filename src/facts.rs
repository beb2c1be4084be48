//! The facts every layer shares, at the bottom of the module graph so that
//! the readers, the nets, training and the simulator agree on them without
//! importing each other: the window the nets take, the image size, the
//! command scale of the built-in data, and the seed mixer every random
//! stream is derived with.

/// Frames in one input window (10 FPS, oldest first).
pub const FRAMES: usize = 6;
/// Future (steering, motor) pairs predicted; step 0 is the command for now.
pub const STEPS: usize = 12;
/// Image size per camera, as the nets see it.
pub const HEIGHT: usize = 94;
pub const WIDTH: usize = 168;
/// Channels of one stereo frame: left RGB, then right RGB.
pub const STEREO_CHANNELS: usize = 2 * 3;
/// 6 frames x 2 cameras x RGB, stacked on channels: `6*frame + 3*camera + colour`.
pub const CHANNELS: usize = FRAMES * STEREO_CHANNELS;
/// Seconds between a window's frames and between its target steps (10 FPS).
pub const STEP_S: f64 = 0.1;
/// The built-in world's camera rate, and the rate the legacy `stride` of
/// configs and checkpoints counted frames at.
pub const BUILTIN_HZ: f64 = 30.0;
/// Top of the built-in data's command scale (BDD's 0..99: 49 is straight
/// ahead and stop).
pub const COMMAND_MAX: f32 = 99.0;

/// SplitMix64's finaliser: a cheap bijective mixer, so that streams seeded
/// from `splitmix(seed ^ tag)` are independent for nearby seeds and tags.
pub fn splitmix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}
