//! `--video OUT.mp4`: one panel per predicted (or driven) frame, encoded
//! as H.264 by OpenH264 (compiled from source by the `openh264` crate) and
//! muxed into MP4 by the `mp4` crate, both from crates.io alone. Baseline
//! profile, an IDR every 30 frames, timestamps from the frames' own stamps.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use openh264::encoder::{Encoder, EncoderConfig};
use openh264::formats::{RgbSliceU8, YUVBuffer};
use plotters::prelude::*;

/// What one video frame shows.
pub struct Panel<'a> {
    /// The camera frame and its saliency overlay, RGB8 at `size`.
    pub camera: &'a [u8],
    pub overlay: &'a [u8],
    pub size: (usize, usize),
    /// Steering, -1 (full right) .. 1 (full left): the reference (recorded,
    /// or the expert's intent) and the net's.
    pub steer: (Option<f64>, f64),
    /// Seconds since the start.
    pub time_s: f64,
    /// A line under the gauge: commands, speed, failures.
    pub text: String,
}

/// The panel's size for frames of `size`: camera and overlay side by side,
/// scaled up to at least 320 wide, a 56-pixel strip below; even sides (4:2:0).
pub fn panel_size((w, h): (usize, usize)) -> (usize, usize, usize) {
    let k = 320usize.div_ceil(w.max(1)).max(1);
    let (cw, ch) = (w * k, h * k);
    ((2 * cw).next_multiple_of(2), (ch + 56).next_multiple_of(2), k)
}

/// Draws `p` as RGB8 of [`panel_size`].
pub fn draw(p: &Panel) -> Result<Vec<u8>> {
    let (w, h) = p.size;
    let (pw, ph, k) = panel_size(p.size);
    let mut buf = vec![16u8; pw * ph * 3];
    for (xoff, src) in [(0, p.camera), (w * k, p.overlay)] {
        for y in 0..h * k {
            for x in 0..w * k {
                let s = ((y / k) * w + x / k) * 3;
                let d = (y * pw + xoff + x) * 3;
                buf[d..d + 3].copy_from_slice(&src[s..s + 3]);
            }
        }
    }
    {
        let area = BitMapBackend::with_buffer(&mut buf, (pw as u32, ph as u32)).into_drawing_area();
        let top = (h * k) as i32;
        let (gx0, gx1, gy) = (20i32, pw as i32 - 20, top + 16);
        let at = |s: f64| gx0 + (((1.0 - s.clamp(-1.0, 1.0)) / 2.0) * (gx1 - gx0) as f64) as i32;
        let err = |e: DrawingAreaErrorKind<_>| anyhow::anyhow!("drawing a video frame: {e:?}");
        area.draw(&Rectangle::new([(gx0, gy - 2), (gx1, gy + 2)], RGBColor(90, 90, 90).filled())).map_err(err)?;
        area.draw(&Rectangle::new([(at(0.0) - 1, gy - 8), (at(0.0) + 1, gy + 8)], RGBColor(200, 200, 200).filled())).map_err(err)?;
        if let Some(r) = p.steer.0 {
            area.draw(&Rectangle::new([(at(r) - 3, gy - 10), (at(r) + 3, gy)], RGBColor(50, 230, 80).filled())).map_err(err)?;
        }
        area.draw(&Rectangle::new([(at(p.steer.1) - 3, gy), (at(p.steer.1) + 3, gy + 10)], RGBColor(255, 115, 25).filled())).map_err(err)?;
        let font = ("sans-serif", 13).into_font().color(&WHITE);
        area.draw(&Text::new(format!("t {:.1} s   {}", p.time_s, p.text), (gx0, top + 32), font)).map_err(err)?;
        area.present().map_err(err)?;
    }
    Ok(buf)
}

/// An MP4 being written: frames in, H.264 samples out, renamed into place by [`Video::finish`].
pub struct Video {
    enc: Encoder,
    size: (usize, usize),
    mp4: Option<mp4::Mp4Writer<BufWriter<File>>>,
    tmp: PathBuf,
    path: PathBuf,
    /// The previous frame's stamp and sample, written once the next one's stamp gives its duration.
    pending: Option<(u64, Vec<u8>, bool)>,
    first_ns: Option<u64>,
    frames: usize,
}

/// Annex-B NAL units (start-code separated).
fn nal_units(b: &[u8]) -> Vec<&[u8]> {
    let mut starts = Vec::new();
    let mut i = 0;
    while i + 3 <= b.len() {
        if b[i] == 0 && b[i + 1] == 0 && b[i + 2] == 1 {
            starts.push(i + 3);
            i += 3;
        } else {
            i += 1;
        }
    }
    starts
        .iter()
        .enumerate()
        .map(|(k, &s)| {
            let mut e = starts.get(k + 1).map_or(b.len(), |n| n - 3);
            while e > s && b[e - 1] == 0 {
                e -= 1; // the zero of a 4-byte start code
            }
            &b[s..e]
        })
        .filter(|n| !n.is_empty())
        .collect()
}

impl Video {
    /// A video of panels `size` (from [`panel_size`]) at `path`.
    pub fn create(path: &Path, size: (usize, usize)) -> Result<Self> {
        if path.extension().and_then(|e| e.to_str()) != Some("mp4") {
            bail!("{}: --video writes MP4; name the file .mp4", path.display());
        }
        let name = path.file_name().context("the video has no file name")?.to_string_lossy().to_string();
        let tmp = path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
        // No frame skipping (its rate control drops frames to meet a bitrate), 2 Mbit/s, an IDR every 30 frames.
        let cfg = EncoderConfig::new()
            .max_frame_rate(openh264::encoder::FrameRate::from_hz(30.0))
            .skip_frames(false)
            .bitrate(openh264::encoder::BitRate::from_bps(2_000_000))
            .intra_frame_period(openh264::encoder::IntraFramePeriod::from_num_frames(30));
        let enc = Encoder::with_api_config(openh264::OpenH264API::from_source(), cfg).context("starting the H.264 encoder")?;
        Ok(Self { enc, size, mp4: None, tmp, path: path.to_path_buf(), pending: None, first_ns: None, frames: 0 })
    }

    /// Appends one panel (RGB8 at the video's size) shown from `stamp_ns` on.
    pub fn push(&mut self, stamp_ns: u64, rgb: &[u8]) -> Result<()> {
        anyhow::ensure!(rgb.len() == self.size.0 * self.size.1 * 3, "a video frame of the wrong size");
        let yuv = YUVBuffer::from_rgb_source(RgbSliceU8::new(rgb, self.size));
        let bs = self.enc.encode(&yuv).context("encoding a video frame")?.to_vec();
        anyhow::ensure!(!bs.is_empty(), "the H.264 encoder skipped a frame");
        let (mut sps, mut pps, mut sample, mut sync) = (None, None, Vec::new(), false);
        for n in nal_units(&bs) {
            match n[0] & 0x1f {
                7 => sps = Some(n.to_vec()),
                8 => pps = Some(n.to_vec()),
                t => {
                    sync |= t == 5;
                    sample.extend((n.len() as u32).to_be_bytes());
                    sample.extend(n);
                }
            }
        }
        if self.mp4.is_none() {
            let (Some(sps), Some(pps)) = (sps, pps) else { bail!("the encoder's first frame has no SPS and PPS") };
            self.start(sps, pps)?;
        }
        let first = *self.first_ns.get_or_insert(stamp_ns);
        let t = stamp_ns.saturating_sub(first);
        if let Some((t0, s, k)) = self.pending.take() {
            self.write(t0, t.saturating_sub(t0).max(1_000_000), s, k)?;
        }
        self.pending = Some((t, sample, sync));
        self.frames += 1;
        Ok(())
    }

    fn start(&mut self, sps: Vec<u8>, pps: Vec<u8>) -> Result<()> {
        let file = File::create(&self.tmp).with_context(|| format!("creating {}", self.tmp.display()))?;
        let brands = ["isom", "iso2", "avc1", "mp41"].iter().map(|b| b.parse().expect("a four-character code")).collect();
        let config = mp4::Mp4Config { major_brand: "isom".parse().expect("fourcc"), minor_version: 512, compatible_brands: brands, timescale: 1000 };
        let mut w = mp4::Mp4Writer::write_start(BufWriter::new(file), &config).context("starting the MP4")?;
        let avc = mp4::AvcConfig { width: self.size.0 as u16, height: self.size.1 as u16, seq_param_set: sps, pic_param_set: pps };
        let track = mp4::TrackConfig { track_type: mp4::TrackType::Video, timescale: 90_000, language: "und".into(), media_conf: mp4::MediaConfig::AvcConfig(avc) };
        w.add_track(&track).context("adding the video track")?;
        self.mp4 = Some(w);
        Ok(())
    }

    /// One sample at `t_ns` (since the first frame) lasting `dur_ns`.
    fn write(&mut self, t_ns: u64, dur_ns: u64, bytes: Vec<u8>, sync: bool) -> Result<()> {
        let ticks = |ns: u64| ns * 9 / 100_000; // 90 kHz
        let s = mp4::Mp4Sample { start_time: ticks(t_ns), duration: ticks(dur_ns) as u32, rendering_offset: 0, is_sync: sync, bytes: bytes::Bytes::from(bytes) };
        self.mp4.as_mut().expect("started").write_sample(1, &s).context("writing a video sample")
    }

    /// Writes the last frame (as long as the one before it) and renames the file into place.
    pub fn finish(mut self, last_dur_ns: u64) -> Result<usize> {
        if let Some((t, s, k)) = self.pending.take() {
            self.write(t, last_dur_ns, s, k)?;
        }
        let Some(mut w) = self.mp4.take() else { bail!("{}: no frames to write", self.path.display()) };
        w.write_end().context("finishing the MP4")?;
        let file = w.into_writer().into_inner().map_err(|e| e.into_error());
        file.and_then(|f| f.sync_all()).with_context(|| format!("writing {}", self.tmp.display()))?;
        std::fs::rename(&self.tmp, &self.path).with_context(|| format!("renaming {} to {}", self.tmp.display(), self.path.display()))?;
        Ok(self.frames)
    }
}

impl Drop for Video {
    fn drop(&mut self) {
        // Unfinished: leave no partial file behind.
        if self.mp4.is_some() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nal_units_split_on_three_and_four_byte_start_codes() {
        let b = [0, 0, 0, 1, 0x67, 1, 2, 0, 0, 1, 0x68, 3, 0, 0, 0, 1, 0x65, 4, 5];
        let n = nal_units(&b);
        assert_eq!(n, vec![&[0x67, 1, 2][..], &[0x68, 3][..], &[0x65, 4, 5][..]]);
    }

    #[test]
    fn a_panel_has_even_sides_and_shows_both_frames() {
        let (pw, ph, k) = panel_size((168, 94));
        assert_eq!((pw, ph, k), (672, 244, 2));
        let cam = vec![200u8; 168 * 94 * 3];
        let ov = vec![40u8; 168 * 94 * 3];
        let p = Panel { camera: &cam, overlay: &ov, size: (168, 94), steer: (Some(0.2), -0.3), time_s: 1.5, text: "x".into() };
        let px = draw(&p).unwrap();
        assert_eq!(px.len(), pw * ph * 3);
        assert_eq!(&px[(10 * pw + 10) * 3..][..3], &[200, 200, 200]);
        assert_eq!(&px[(10 * pw + 400) * 3..][..3], &[40, 40, 40]);
    }
}
