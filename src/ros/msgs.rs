//! The ROS 2 messages drive writes and reads, with their `ros2msg` schema
//! texts (copied from what rosbag2 on Humble records, so that Foxglove and
//! `mcap-ros2-support` decode drive's files like any other bag).

use super::cdr::{CdrError, CdrReader, CdrWriter};

pub const COMPRESSED_IMAGE: &str = "sensor_msgs/msg/CompressedImage";
pub const IMU: &str = "sensor_msgs/msg/Imu";
pub const FLOAT32: &str = "std_msgs/msg/Float32";
pub const UINT8: &str = "std_msgs/msg/UInt8";
pub const BOOL: &str = "std_msgs/msg/Bool";
pub const BOOL_SCHEMA: &str = "bool data\n";

pub const COMPRESSED_IMAGE_SCHEMA: &str = include_str!("schemas/CompressedImage.msg");
pub const IMU_SCHEMA: &str = include_str!("schemas/Imu.msg");
pub const FLOAT32_SCHEMA: &str = "float32 data\n";
pub const ACKERMANN: &str = "ackermann_msgs/msg/AckermannDriveStamped";
/// As rosbag2 records it: the message, then each type it uses.
pub const ACKERMANN_SCHEMA: &str = "std_msgs/Header header\nAckermannDrive drive\n\n\
================================================================================\nMSG: ackermann_msgs/AckermannDrive\n\
float32 steering_angle\nfloat32 steering_angle_velocity\nfloat32 speed\nfloat32 acceleration\nfloat32 jerk\n\n\
================================================================================\nMSG: std_msgs/Header\n\
builtin_interfaces/Time stamp\nstring frame_id\n\n\
================================================================================\nMSG: builtin_interfaces/Time\n\
int32 sec\nuint32 nanosec\n";
pub const UINT8_SCHEMA: &str = "uint8 data\n";

/// `builtin_interfaces/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    pub fn from_nanos(ns: u64) -> Self {
        Self { sec: (ns / 1_000_000_000) as i32, nanosec: (ns % 1_000_000_000) as u32 }
    }
    pub fn nanos(self) -> i64 {
        self.sec as i64 * 1_000_000_000 + self.nanosec as i64
    }
}

/// `std_msgs/Header`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

impl Header {
    fn write(&self, w: &mut CdrWriter) {
        w.i32(self.stamp.sec);
        w.u32(self.stamp.nanosec);
        w.string(&self.frame_id);
    }
    fn read(r: &mut CdrReader) -> Result<Self, CdrError> {
        let sec = r.i32()?;
        let nanosec = r.u32()?;
        Ok(Self { stamp: Time { sec, nanosec }, frame_id: r.string()? })
    }
}

/// `sensor_msgs/msg/CompressedImage`, borrowing its data from the payload.
#[derive(Clone, Debug, PartialEq)]
pub struct CompressedImage<'a> {
    pub header: Header,
    pub format: String,
    pub data: &'a [u8],
}

impl<'a> CompressedImage<'a> {
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(self.data.len() + 64);
        self.header.write(&mut w);
        w.string(&self.format);
        w.bytes(self.data);
        w.finish()
    }
    pub fn decode(payload: &'a [u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(payload)?;
        let header = Header::read(&mut r)?;
        let format = r.string()?;
        let data = r.bytes()?;
        Ok(Self { header, format, data })
    }
}

/// `sensor_msgs/msg/Imu`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Imu {
    pub header: Header,
    /// x, y, z, w
    pub orientation: [f64; 4],
    pub orientation_covariance: [f64; 9],
    pub angular_velocity: [f64; 3],
    pub angular_velocity_covariance: [f64; 9],
    pub linear_acceleration: [f64; 3],
    pub linear_acceleration_covariance: [f64; 9],
}

impl Imu {
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(360);
        self.header.write(&mut w);
        let all = [
            &self.orientation[..],
            &self.orientation_covariance,
            &self.angular_velocity,
            &self.angular_velocity_covariance,
            &self.linear_acceleration,
            &self.linear_acceleration_covariance,
        ];
        for v in all.into_iter().flatten() {
            w.f64(*v);
        }
        w.finish()
    }
    pub fn decode(payload: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(payload)?;
        Ok(Self {
            header: Header::read(&mut r)?,
            orientation: r.f64_array()?,
            orientation_covariance: r.f64_array()?,
            angular_velocity: r.f64_array()?,
            angular_velocity_covariance: r.f64_array()?,
            linear_acceleration: r.f64_array()?,
            linear_acceleration_covariance: r.f64_array()?,
        })
    }
}

pub fn encode_f32(v: f32) -> Vec<u8> {
    let mut w = CdrWriter::with_capacity(4);
    w.f32(v);
    w.finish()
}

/// `ackermann_msgs/msg/AckermannDriveStamped` with a steering angle and a speed.
pub fn encode_ackermann(header: &Header, steering_angle: f32, speed: f32) -> Vec<u8> {
    let mut w = CdrWriter::with_capacity(48);
    header.write(&mut w);
    for v in [steering_angle, 0.0, speed, 0.0, 0.0] {
        w.f32(v);
    }
    w.finish()
}

/// `std_msgs/msg/Bool`: one byte, 0 or 1.
pub fn encode_bool(v: bool) -> Vec<u8> {
    encode_u8(u8::from(v))
}

pub fn encode_u8(v: u8) -> Vec<u8> {
    let mut w = CdrWriter::with_capacity(1);
    w.u8(v);
    w.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compressed_image_round_trip() {
        let msg = CompressedImage {
            header: Header { stamp: Time { sec: 5, nanosec: 7 }, frame_id: "camera_left".into() },
            format: "jpeg".into(),
            data: &[1, 2, 3, 4, 5],
        };
        let bytes = msg.encode();
        assert_eq!(CompressedImage::decode(&bytes).unwrap(), msg);
        // Truncated anywhere: an error, never a panic.
        for n in 0..bytes.len() {
            assert!(CompressedImage::decode(&bytes[..n]).is_err(), "cut at {n}");
        }
    }

    #[test]
    fn imu_round_trip() {
        let mut imu = Imu::default();
        imu.header.frame_id = "imu".into();
        imu.orientation = [0.0, 0.0, 0.5, 0.866];
        imu.angular_velocity = [0.0, 0.0, 0.3];
        imu.linear_acceleration = [0.1, 0.2, 9.81];
        assert_eq!(Imu::decode(&imu.encode()).unwrap(), imu);
    }
}
