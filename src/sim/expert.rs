//! The driver who records the runs: pure pursuit on the centre line, with
//! smooth steering noise and episodes of drifting towards the edge followed
//! by a recovery, so that the data shows the net how to come back from
//! off-centre states (the paper got these from a second round of data
//! collection with interventions).
//!
//! What it records is its intent: the command that pursues the centre line
//! itself at its planned speed. What moves the car is that intent plus the
//! drift episode's offset and a wobble. This is noise injection (DART:
//! Laskey et al., 2017): the perturbations take the car into off-centre
//! states, and every label there says how to get back. Labels that
//! repeated the wobble and the drift would teach a net to continue
//! whatever it sees the car doing (both can be read off the last frames),
//! which in closed loop feeds back: an FCN trained on such labels to 0.30x
//! the mean's steering error drove 35.5% autonomy by day.
//!
//! Its speed follows what its camera shows, as a person's does: slower for
//! the sharpest curve within the road it can see, slower in poor light
//! (which also shows less road), plus a slow wander of a few percent. Runs
//! differ in top speed by at most 3%, so a net that reads the road and the
//! light can predict the motor command; an invisible per-run cruise speed
//! (what the first built-in sets had) cannot be learned from frames.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::car::{Car, DT, MAX_STEER_RAD, WHEELBASE, motor_for_speed, steer_command};
use super::render::Look;
use super::track::Track;

/// Top speed on a straight in full daylight (m/s), before the run's spread.
pub const TOP_SPEED: f32 = 1.45;
/// A run's top speed is `TOP_SPEED` times a factor drawn in 1 +- this.
const RUN_SPREAD: f32 = 0.03;
/// Speed divides by 1 + `CURVE_SLOWING` x the curvature (1/m) ahead.
const CURVE_SLOWING: f32 = 2.5;
/// The within-run wander of the speed: an Ornstein-Uhlenbeck factor with
/// this standard deviation and time constant (s).
const WANDER_SD: f32 = 0.03;
const WANDER_TAU: f32 = 2.5;

/// The speed the expert sets for `kmax` (the sharpest curvature ahead, 1/m)
/// in light of `visibility` (see [`Look::visibility`]), before the run's
/// spread and the wander: the deterministic part of its speed.
pub fn planned_speed(kmax: f32, visibility: f32) -> f32 {
    TOP_SPEED * light_factor(visibility) / (1.0 + CURVE_SLOWING * kmax)
}

/// Full speed by day, about 0.85 at dusk, 0.7 at night.
fn light_factor(visibility: f32) -> f32 {
    0.6 + 0.4 * visibility.clamp(0.0, 1.0)
}

/// How far ahead (m) the expert reads the road's curvature: about 3 m by
/// day, 1.7 m in the headlight at night.
pub fn sight_m(visibility: f32) -> f32 {
    1.2 + 1.8 * visibility.clamp(0.0, 1.0)
}

#[derive(Clone, Copy, Debug)]
enum Drift {
    /// Driving the centre line; counts down to the next episode.
    Centre { next_in: f32 },
    /// Easing to `offset` metres (positive = left), then holding it.
    Away { offset: f32, ramp: f32, hold: f32, t: f32 },
    /// Returning to the centre line.
    Back { from: f32, ramp: f32, t: f32 },
}

pub struct Expert {
    rng: ChaCha8Rng,
    /// This run's top speed factor, 1 +- `RUN_SPREAD`.
    run_factor: f32,
    visibility: f32,
    /// Ornstein-Uhlenbeck steering noise, in command units.
    noise: f32,
    /// Ornstein-Uhlenbeck speed wander, a relative factor around 0.
    wander: f32,
    drift: Drift,
    /// Nearest centre-line index, tracked from tick to tick.
    pub progress: Option<usize>,
}

/// What the expert sends this tick, what it means to do, and where it thinks it is.
#[derive(Clone, Copy, Debug)]
pub struct Command {
    /// Sent to the car: the intent plus the drift offset, the wobble and a jitter.
    pub steering: f32,
    pub motor: f32,
    /// The intent, recorded as the label: pursuit of the centre line at the
    /// planned speed (with the slow wander, which is intent: a person's pace varies).
    pub intent_steering: f32,
    pub intent_motor: f32,
    /// Target lateral offset of the current drift episode (0 on the centre line).
    pub target_offset: f32,
}

impl Expert {
    /// The expert of run `seed`, driving in the light of `look`.
    pub fn new(seed: u64, look: &Look) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x6578_7065);
        let run_factor = rng.random_range(1.0 - RUN_SPREAD..1.0 + RUN_SPREAD);
        let next_in = rng.random_range(2.0..6.0);
        Self { rng, run_factor, visibility: look.visibility(), noise: 0.0, wander: 0.0, drift: Drift::Centre { next_in }, progress: None }
    }

    /// This run's speed on a straight (m/s), before the wander.
    pub fn top_speed(&self) -> f32 {
        planned_speed(0.0, self.visibility) * self.run_factor
    }

    /// The sharpest curvature (1/m, unsigned) within sight ahead of centre-line point `i`.
    pub fn curvature_ahead(&self, track: &Track, i: usize) -> f32 {
        let ahead = (sight_m(self.visibility) * track.points_per_metre()) as isize;
        (0..ahead).step_by(2).map(|k| track.curvature[track.wrap(i, k)].abs()).fold(0.0, f32::max)
    }

    fn target_offset(&mut self, width: f32) -> f32 {
        let max_off = width / 2.0 - 0.08;
        match &mut self.drift {
            Drift::Centre { next_in } => {
                *next_in -= DT;
                if *next_in <= 0.0 {
                    let side = if self.rng.random_bool(0.5) { 1.0 } else { -1.0 };
                    let offset = side * self.rng.random_range(0.45..1.0) * max_off;
                    self.drift = Drift::Away {
                        offset,
                        ramp: self.rng.random_range(0.8..2.0),
                        hold: self.rng.random_range(0.3..1.5),
                        t: 0.0,
                    };
                }
                0.0
            }
            Drift::Away { offset, ramp, hold, t } => {
                *t += DT;
                let o = *offset * smooth(*t / *ramp);
                if *t >= *ramp + *hold {
                    self.drift = Drift::Back { from: *offset, ramp: self.rng.random_range(0.6..1.5), t: 0.0 };
                }
                o
            }
            Drift::Back { from, ramp, t } => {
                *t += DT;
                let o = *from * (1.0 - smooth(*t / *ramp));
                if *t >= *ramp {
                    self.drift = Drift::Centre { next_in: self.rng.random_range(3.0..9.0) };
                }
                o
            }
        }
    }

    pub fn command(&mut self, car: &Car, track: &Track) -> Command {
        let i = track.nearest(car.x, car.y, self.progress, 40);
        self.progress = Some(i);
        let offset = self.target_offset(track.width);

        // Pure pursuit on the (offset) centre line, looking further ahead when faster.
        let look = 0.7 + 0.45 * car.v;
        let j = track.wrap(i, (look * track.points_per_metre()) as isize);
        let pursue = |offset: f32| {
            let (p, t) = (track.pts[j], track.tangent[j]);
            let goal = [p[0] - t[1] * offset, p[1] + t[0] * offset];
            let (dx, dy) = (goal[0] - car.x, goal[1] - car.y);
            let (c, s) = (car.yaw.cos(), car.yaw.sin());
            let (lx, ly) = (c * dx + s * dy, -s * dx + c * dy);
            let ld2 = (lx * lx + ly * ly).max(1e-4);
            steer_command((2.0 * WHEELBASE * ly / ld2).atan().clamp(-MAX_STEER_RAD, MAX_STEER_RAD))
        };

        // Smooth human-like wobble: an OU process with a ~0.5 s time constant.
        let gauss = self.rng.random_range(-1.0f32..1.0) + self.rng.random_range(-1.0f32..1.0);
        self.noise += -self.noise * DT / 0.5 + gauss * 2.2 * (DT / 0.5).sqrt();
        let steering = (pursue(offset) + self.noise).clamp(0.0, crate::facts::COMMAND_MAX);
        let intent_steering = pursue(0.0);

        // Speed: the road in sight and the light, the run's few percent, a slow wander.
        let gauss = self.rng.random_range(-1.0f32..1.0) + self.rng.random_range(-1.0f32..1.0);
        // The sum of two uniforms has variance 2/3: scale to WANDER_SD at equilibrium.
        self.wander += -self.wander * DT / WANDER_TAU + gauss * WANDER_SD * (1.5 * 2.0 * DT / WANDER_TAU).sqrt();
        let v = planned_speed(self.curvature_ahead(track, i), self.visibility) * self.run_factor * (1.0 + self.wander);
        let intent_motor = motor_for_speed(v);
        let motor = intent_motor + self.rng.random_range(-0.2..0.2);
        Command { steering, motor, intent_steering, intent_motor, target_offset: offset }
    }
}

fn smooth(x: f32) -> f32 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}
