//! Message payloads -> images and numbers. Pure functions over bytes; the
//! decoder is chosen once per channel from its message encoding and schema,
//! and anything drive cannot read is a clear error naming topic and schema.

use anyhow::{Context, Result, anyhow, bail};
use base64::Engine;
use image::RgbImage;

use super::mcap_read::ChannelInfo;
use crate::ros::cdr::CdrReader;
use crate::ros::msgs::{CompressedImage, Imu};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Decoder {
    CompressedImage,
    RawImage,
    Float32,
    Float64,
    UInt8,
    Int32,
    /// `std_msgs/msg/Bool`: 0 or 1.
    Bool,
    Ackermann,
    Imu,
    /// `foxglove.CompressedImage` as JSON.
    JsonCompressedImage,
    /// Any JSON message; controls read a numeric field by path.
    Json,
}

impl Decoder {
    pub fn is_image(self) -> bool {
        matches!(self, Decoder::CompressedImage | Decoder::RawImage | Decoder::JsonCompressedImage)
    }
}

/// Picks the decoder for a channel, or says why there is none.
pub fn decoder_for(ch: &ChannelInfo) -> Result<Decoder, String> {
    let schema = ch.schema_name();
    let d = match (ch.message_encoding.as_str(), schema) {
        ("cdr", "sensor_msgs/msg/CompressedImage") => Decoder::CompressedImage,
        ("cdr", "sensor_msgs/msg/Image") => Decoder::RawImage,
        ("cdr", "std_msgs/msg/Float32") => Decoder::Float32,
        ("cdr", "std_msgs/msg/Float64") => Decoder::Float64,
        ("cdr", "std_msgs/msg/UInt8") => Decoder::UInt8,
        ("cdr", "std_msgs/msg/Int32") => Decoder::Int32,
        ("cdr", "std_msgs/msg/Bool") => Decoder::Bool,
        ("cdr", "ackermann_msgs/msg/AckermannDriveStamped") => Decoder::Ackermann,
        ("cdr", "sensor_msgs/msg/Imu") => Decoder::Imu,
        ("json", "foxglove.CompressedImage") => Decoder::JsonCompressedImage,
        ("json", _) => Decoder::Json,
        (enc, _) => {
            let what = if schema.is_empty() { "no schema".to_string() } else { format!("schema {schema}") };
            return Err(match enc {
                "cdr" => format!("topic {}: {what} (cdr) is not a message type drive reads", ch.topic),
                _ => format!("topic {}: message encoding '{enc}' ({what}) is not supported; drive reads ROS 2 CDR and JSON", ch.topic),
            });
        }
    };
    Ok(d)
}

/// A control or state value: `field` is `data` for std_msgs, or a path such
/// as `drive.steering_angle` for Ackermann and JSON messages.
pub fn scalar(d: Decoder, field: &str, payload: &[u8]) -> Result<f64> {
    match d {
        Decoder::Float32 | Decoder::Float64 | Decoder::UInt8 | Decoder::Int32 | Decoder::Bool => {
            if field != "data" {
                bail!("std_msgs messages have only the field 'data', not '{field}'");
            }
            let mut r = CdrReader::new(payload)?;
            Ok(match d {
                Decoder::Float32 => r.f32()? as f64,
                Decoder::Float64 => r.f64()?,
                Decoder::UInt8 => r.u8()? as f64,
                Decoder::Bool => f64::from(r.u8()? != 0),
                _ => r.i32()? as f64,
            })
        }
        Decoder::Ackermann => {
            let mut r = CdrReader::new(payload)?;
            let _sec = r.i32()?;
            let _nsec = r.u32()?;
            let _frame = r.string()?;
            let v: [f32; 5] = [r.f32()?, r.f32()?, r.f32()?, r.f32()?, r.f32()?];
            let names = ["steering_angle", "steering_angle_velocity", "speed", "acceleration", "jerk"];
            let name = field.strip_prefix("drive.").unwrap_or(field);
            let i = names
                .iter()
                .position(|n| *n == name)
                .ok_or_else(|| anyhow!("AckermannDriveStamped has no field '{field}' (try drive.steering_angle or drive.speed)"))?;
            Ok(v[i] as f64)
        }
        Decoder::Imu => {
            let imu = Imu::decode(payload)?;
            match field {
                "angular_velocity.z" => Ok(imu.angular_velocity[2]),
                "linear_acceleration.x" => Ok(imu.linear_acceleration[0]),
                _ => bail!("Imu field '{field}' is not readable as a control"),
            }
        }
        Decoder::Json => {
            let v: serde_json::Value = serde_json::from_slice(payload).context("parsing JSON")?;
            let mut cur = &v;
            for part in field.split('.') {
                cur = cur.get(part).ok_or_else(|| anyhow!("JSON message has no field '{field}'"))?;
            }
            cur.as_f64().or_else(|| cur.as_bool().map(f64::from)).ok_or_else(|| anyhow!("JSON field '{field}' is not a number or a bool"))
        }
        _ => bail!("an image topic cannot be read as a number"),
    }
}

/// Image size and format without decoding pixels, for reports.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageInfo {
    pub format: String,
    pub bytes: usize,
    pub stamp_ns: Option<i64>,
}

/// Decodes an image message to RGB8.
pub fn image(d: Decoder, payload: &[u8]) -> Result<(RgbImage, ImageInfo)> {
    match d {
        Decoder::CompressedImage => {
            let m = CompressedImage::decode(payload)?;
            let img = compressed(m.data, &m.format)?;
            Ok((img, ImageInfo { format: m.format, bytes: m.data.len(), stamp_ns: Some(m.header.stamp.nanos()) }))
        }
        Decoder::RawImage => raw_image(payload),
        Decoder::JsonCompressedImage => {
            let v: serde_json::Value = serde_json::from_slice(payload).context("parsing foxglove.CompressedImage JSON")?;
            let format = v.get("format").and_then(|f| f.as_str()).unwrap_or("").to_string();
            let b64 = v.get("data").and_then(|d| d.as_str()).context("foxglove.CompressedImage without a base64 'data' string")?;
            let data = base64::engine::general_purpose::STANDARD.decode(b64).context("decoding base64 image data")?;
            let stamp = v.get("timestamp").and_then(|t| Some(t.get("sec")?.as_i64()? * 1_000_000_000 + t.get("nsec")?.as_i64()?));
            let img = compressed(&data, &format)?;
            Ok((img, ImageInfo { format, bytes: data.len(), stamp_ns: stamp }))
        }
        _ => bail!("not an image message"),
    }
}

/// A compressed image (JPEG or PNG; an empty `format` means JPEG) to RGB8.
pub fn compressed(data: &[u8], format: &str) -> Result<RgbImage> {
    let f = format.to_ascii_lowercase();
    let kind = if f.contains("png") {
        image::ImageFormat::Png
    } else if f.contains("jpeg") || f.contains("jpg") || f.is_empty() {
        image::ImageFormat::Jpeg
    } else {
        bail!("image format '{format}' is not supported (jpeg, png)");
    };
    // A damaged header can claim any size; the limits turn that into an error
    // instead of a giant allocation (8192 px a side covers any car camera).
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(8192);
    limits.max_image_height = Some(8192);
    limits.max_alloc = Some(256 << 20);
    let mut reader = image::ImageReader::with_format(std::io::Cursor::new(data), kind);
    reader.limits(limits);
    let img = reader.decode().with_context(|| format!("decoding {} bytes of {format}", data.len()))?;
    Ok(img.to_rgb8())
}

/// `sensor_msgs/msg/Image`: rgb8, bgr8, rgba8, bgra8, mono8.
fn raw_image(payload: &[u8]) -> Result<(RgbImage, ImageInfo)> {
    let mut r = CdrReader::new(payload)?;
    let sec = r.i32()?;
    let nsec = r.u32()?;
    let _frame = r.string()?;
    let height = r.u32()? as usize;
    let width = r.u32()? as usize;
    let encoding = r.string()?;
    let _big_endian = r.u8()?;
    let step = r.u32()? as usize;
    let data = r.bytes()?;
    let channels = match encoding.as_str() {
        "rgb8" | "bgr8" => 3,
        "rgba8" | "bgra8" => 4,
        "mono8" => 1,
        other => bail!("Image encoding '{other}' is not supported (rgb8, bgr8, rgba8, bgra8, mono8)"),
    };
    if width == 0 || height == 0 || step < width * channels || data.len() < step * (height - 1) + width * channels {
        bail!("Image {width}x{height} {encoding} with step {step} needs more than its {} data bytes", data.len());
    }
    let mut img = RgbImage::new(width as u32, height as u32);
    for y in 0..height {
        let row = &data[y * step..y * step + width * channels];
        for x in 0..width {
            let p = &row[x * channels..x * channels + channels];
            let rgb = match encoding.as_str() {
                "rgb8" | "rgba8" => [p[0], p[1], p[2]],
                "bgr8" | "bgra8" => [p[2], p[1], p[0]],
                _ => [p[0], p[0], p[0]],
            };
            img.put_pixel(x as u32, y as u32, image::Rgb(rgb));
        }
    }
    let info = ImageInfo { format: format!("raw {encoding} step {step}"), bytes: data.len(), stamp_ns: Some(sec as i64 * 1_000_000_000 + nsec as i64) };
    Ok((img, info))
}

/// Resizes to what the nets see, if needed.
pub fn to_net_size(img: RgbImage, width: u32, height: u32) -> RgbImage {
    if img.width() == width && img.height() == height {
        img
    } else {
        image::imageops::resize(&img, width, height, image::imageops::FilterType::Triangle)
    }
}
