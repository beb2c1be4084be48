//! A 1:10 car as a kinematic bicycle, stepped at the camera rate (30 Hz).
//! Commands are on the BDD scale the paper's cars logged: steering 0..99
//! with 49 straight ahead (above 49 turns left), motor 0..99 with 49 stop
//! (above 49 forward; below brakes).

use crate::facts::COMMAND_MAX;

pub const HZ: f32 = 30.0;
pub const DT: f32 = 1.0 / HZ;
pub const WHEELBASE: f32 = 0.30;
/// Distance between the two front wheels.
const TRACK_WIDTH: f32 = 0.20;
pub const MAX_STEER_RAD: f32 = 25.0 * std::f32::consts::PI / 180.0;
/// Speed at motor 99.
const MAX_SPEED: f32 = 4.0;
/// First-order lag from the motor command to the speed.
const SPEED_TAU: f32 = 0.4;
/// Steering servo lag.
const STEER_TAU: f32 = 0.06;

pub const STEER_CENTRE: f32 = 49.0;
pub const MOTOR_STOP: f32 = 49.0;

#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Car {
    /// Rear-axle centre, world frame (m).
    pub x: f32,
    pub y: f32,
    pub yaw: f32,
    /// Forward speed (m/s).
    pub v: f32,
    /// Front-wheel angle (rad, positive = left).
    pub steer: f32,
    /// Acceleration of the last step, for the IMU.
    pub accel: f32,
}

/// Steering command -> front-wheel angle.
fn steer_angle(cmd: f32) -> f32 {
    ((cmd - STEER_CENTRE) / 50.0).clamp(-1.0, 1.0) * MAX_STEER_RAD
}

/// Front-wheel angle -> steering command (inverse of [`steer_angle`]).
pub fn steer_command(angle: f32) -> f32 {
    (STEER_CENTRE + angle / MAX_STEER_RAD * 50.0).clamp(0.0, COMMAND_MAX)
}

fn speed_for_motor(cmd: f32) -> f32 {
    ((cmd - MOTOR_STOP) / 50.0).max(0.0) * MAX_SPEED
}

pub fn motor_for_speed(v: f32) -> f32 {
    (MOTOR_STOP + v / MAX_SPEED * 50.0).clamp(0.0, COMMAND_MAX)
}

impl Car {
    /// The car `a` (0..1) of the way to `next`, one tick later: where a
    /// camera frame between two ticks sees it (the heading the short way round).
    pub fn towards(&self, next: &Car, a: f32) -> Car {
        let lerp = |x: f32, y: f32| x + (y - x) * a;
        let mut dyaw = next.yaw - self.yaw;
        dyaw -= std::f32::consts::TAU * (dyaw / std::f32::consts::TAU).round();
        Car { x: lerp(self.x, next.x), y: lerp(self.y, next.y), yaw: self.yaw + dyaw * a, v: lerp(self.v, next.v), steer: lerp(self.steer, next.steer), accel: self.accel }
    }

    pub fn step(&mut self, steer_cmd: f32, motor_cmd: f32) {
        let target = steer_angle(steer_cmd);
        self.steer += (target - self.steer) * (DT / STEER_TAU).min(1.0);
        let vt = speed_for_motor(motor_cmd);
        let v0 = self.v;
        self.v += (vt - self.v) * (DT / SPEED_TAU).min(1.0);
        self.accel = (self.v - v0) / DT;
        self.x += self.v * self.yaw.cos() * DT;
        self.y += self.v * self.yaw.sin() * DT;
        self.yaw += self.v / WHEELBASE * self.steer.tan() * DT;
        self.yaw = (self.yaw + std::f32::consts::PI).rem_euclid(std::f32::consts::TAU) - std::f32::consts::PI;
    }

    pub fn yaw_rate(&self) -> f32 {
        self.v / WHEELBASE * self.steer.tan()
    }

    /// World positions of the left and right front wheels.
    pub fn front_wheels(&self) -> [[f32; 2]; 2] {
        let (c, s) = (self.yaw.cos(), self.yaw.sin());
        let fx = self.x + WHEELBASE * c;
        let fy = self.y + WHEELBASE * s;
        let h = TRACK_WIDTH / 2.0;
        [[fx - s * h, fy + c * h], [fx + s * h, fy - c * h]]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_left_turns_on_the_kinematic_radius() {
        let mut car = Car::default();
        for _ in 0..300 {
            car.step(COMMAND_MAX, motor_for_speed(1.0));
        }
        // Steady state: yaw rate = v / L * tan(25 deg).
        let want = car.v / WHEELBASE * MAX_STEER_RAD.tan();
        assert!((car.yaw_rate() - want).abs() < 1e-3);
        assert!((car.v - 1.0).abs() < 0.01, "speed {}", car.v);
        assert!(car.yaw_rate() > 0.0, "steering above 49 turns left");
    }

    #[test]
    fn command_scales_invert() {
        for a in [-0.4f32, -0.1, 0.0, 0.2, 0.43] {
            assert!((steer_angle(steer_command(a)) - a).abs() < 1e-5);
        }
        assert_eq!(speed_for_motor(49.0), 0.0);
        assert_eq!(speed_for_motor(20.0), 0.0);
        assert!((speed_for_motor(motor_for_speed(1.3)) - 1.3).abs() < 1e-5);
    }
}
