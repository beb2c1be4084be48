"""The car for tests/pilot_dds.rs: Eclipse Cyclone DDS (a ROS 2 RMW, not
drive's DDS stack) publishes a recording's stereo frames as
sensor_msgs/CompressedImage and a driving mode as std_msgs/UInt8, and
records the ackermann_msgs/AckermannDriveStamped commands drive_pilot sends.

    python dds_car.py RUN.mcap RESULT.json DOMAIN
    python dds_car.py --listen RUN.mcap RESULT.json DOMAIN SECONDS   (for drive replay)

With DDS_CAR_RAW=FRAMES.bin the cameras are raw sensor_msgs/Image instead,
on rt/cam/{left,right}/image: FRAMES.bin holds the recording's frames as
the test decoded them (u64 stamp, u32 width, u32 height, then left and
right RGB), the left sent as rgb8, the right as bgr8 with padded rows,
and the corrupt frames are Images whose data is shorter than step x height.

Phases (frame counts of the recording's frames, published at 30 Hz):
  autonomy   mode 2, the first half of the frames
  person     mode 1 (a person drives), 30 frames: the node must stay silent
  corrupt    mode 2, 3 frame pairs whose JPEG bytes are garbage: a stop
  rest       mode 2, the remaining frames
  silence    no frames for 1 s: a stop after --stale-ms
Then it waits for the node's SIGTERM stop (the test sends it) until
RESULT.json's sibling STOP file appears, and writes what it received.
"""

import json
import os
import sys
import time
from dataclasses import dataclass

from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float32, int32, sequence, uint8, uint32
from cyclonedds.pub import DataWriter
from cyclonedds.qos import Policy, Qos
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class CompressedImage(IdlStruct, typename="sensor_msgs::msg::dds_::CompressedImage_"):
    header: Header
    format: str
    data: sequence[uint8]


@dataclass
class Image(IdlStruct, typename="sensor_msgs::msg::dds_::Image_"):
    header: Header
    height: uint32
    width: uint32
    encoding: str
    is_bigendian: uint8
    step: uint32
    data: sequence[uint8]


def raw_frames(path):
    """(stamp_ns, (w, h, left_rgb), (w, h, right_rgb)) from the test's FRAMES.bin."""
    out, b, i = [], open(path, "rb").read(), 0
    while i < len(b):
        t, w, h = int.from_bytes(b[i : i + 8], "little"), int.from_bytes(b[i + 8 : i + 12], "little"), int.from_bytes(b[i + 12 : i + 16], "little")
        n, i = w * h * 3, i + 16
        out.append((t, (w, h, b[i : i + n]), (w, h, b[i + n : i + 2 * n])))
        i += 2 * n
    return out


def as_image(header, frame, bgr_padded):
    """An Image message: rgb8 rows as given, or bgr8 rows with 2 bytes of padding each."""
    if isinstance(frame, bytes):  # a corrupt frame: data too short for its size
        return Image(header, 94, 168, "rgb8", 0, 168 * 3, list(frame))
    w, h, rgb = frame
    if not bgr_padded:
        return Image(header, h, w, "rgb8", 0, w * 3, list(rgb))
    rows = []
    for y in range(h):
        row = bytearray(rgb[y * w * 3 : (y + 1) * w * 3])
        row[0::3], row[2::3] = row[2::3], row[0::3]
        rows.append(bytes(row) + b"\x00\x00")
    return Image(header, h, w, "bgr8", 0, w * 3 + 2, list(b"".join(rows)))


@dataclass
class UInt8(IdlStruct, typename="std_msgs::msg::dds_::UInt8_"):
    data: uint8


@dataclass
class AckermannDrive(IdlStruct, typename="ackermann_msgs::msg::dds_::AckermannDrive_"):
    steering_angle: float32
    steering_angle_velocity: float32
    speed: float32
    acceleration: float32
    jerk: float32


@dataclass
class AckermannDriveStamped(IdlStruct, typename="ackermann_msgs::msg::dds_::AckermannDriveStamped_"):
    header: Header
    drive: AckermannDrive


def frames(path):
    """(stamp_ns, left_jpeg, right_jpeg) of the recording, in order."""
    left, right = {}, {}
    with open(path, "rb") as f:
        for _, ch, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
            topics=["/camera/left/image_raw/compressed", "/camera/right/image_raw/compressed"]
        ):
            t = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            (left if "left" in ch.topic else right)[t] = bytes(msg.data)
    return [(t, left[t], right[t]) for t in sorted(left) if t in right]


def listen(run, out, domain, seconds):
    """`drive replay`'s far end: the left camera's messages as Cyclone receives them."""
    dp = DomainParticipant(domain)
    reader = DataReader(dp, Topic(dp, "rt/camera/left/image_raw/compressed", CompressedImage), qos=Qos(Policy.Reliability.BestEffort))
    got = []
    with open(out + ".ready", "w") as f:
        f.write("ready")
    end = time.time() + seconds
    while time.time() < end:
        for s in reader.take(N=100):
            if hasattr(s, "header"):
                got.append({"at": time.time(), "stamp_ns": s.header.stamp.sec * 1_000_000_000 + s.header.stamp.nanosec, "data": bytes(s.data).hex()})
        time.sleep(0.005)
    want = {t: l.hex() for t, l, _ in frames(run)}
    with open(out, "w") as f:
        json.dump({"received": got, "recorded": want}, f)


def main():
    if sys.argv[1] == "--listen":
        return listen(sys.argv[2], sys.argv[3], int(sys.argv[4]), float(sys.argv[5]))
    run, out, domain = sys.argv[1], sys.argv[2], int(sys.argv[3])
    dp = DomainParticipant(domain)
    sensor = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(5))
    reliable = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepLast(10))
    raw = os.environ.get("DDS_CAR_RAW")
    # The left camera best effort (as ROS 2 camera drivers publish), the right reliable: the node takes both.
    if raw:
        cams = [DataWriter(dp, Topic(dp, f"rt/cam/{s}/image", Image), qos=q) for s, q in (("left", sensor), ("right", reliable))]
    else:
        cams = [DataWriter(dp, Topic(dp, f"rt/cam/{s}/compressed", CompressedImage), qos=q) for s, q in (("left", sensor), ("right", reliable))]
    mode = DataWriter(dp, Topic(dp, "rt/car/mode", UInt8), qos=reliable)
    got = []
    reader = DataReader(dp, Topic(dp, "rt/cmd", AckermannDriveStamped), qos=reliable)
    phase = ["waiting"]

    def drain():
        for s in reader.take(N=100):
            if not hasattr(s, "header"):
                continue  # the writer went away (the node exited): no data
            got.append(
                {
                    "phase": phase[0],
                    "stamp_ns": s.header.stamp.sec * 1_000_000_000 + s.header.stamp.nanosec,
                    "steering": s.drive.steering_angle,
                    "speed": s.drive.speed,
                }
            )

    fs = raw_frames(raw) if raw else frames(run)
    # Discovery: until the node's command reader and our writers have matched.
    deadline = time.time() + 20
    while time.time() < deadline and not (cams[0].get_matched_subscriptions() and reader.get_matched_publications()):
        time.sleep(0.1)
    time.sleep(0.5)

    def send(t, l, r, ph):
        phase[0] = ph
        for k, (w, data) in enumerate(((cams[0], l), (cams[1], r))):
            h = Header(Time(t // 1_000_000_000, t % 1_000_000_000), "camera")
            w.write(as_image(h, data, k == 1) if raw else CompressedImage(h, "jpeg", list(data)))
        time.sleep(1 / 30)
        drain()

    half = len(fs) // 2
    mode.write(UInt8(2))
    for t, l, r in fs[:half]:
        send(t, l, r, "autonomy")
    mode.write(UInt8(1))
    time.sleep(0.1)
    for t, l, r in fs[half : half + 30]:
        send(t, l, r, "person")
    mode.write(UInt8(2))
    time.sleep(0.1)
    rest = fs[half + 30 :]
    for t, _, _ in rest[:3]:
        send(t, b"not a jpeg", b"not a jpeg", "corrupt")
    for t, l, r in rest[3:]:
        send(t, l, r, "rest")
    phase[0] = "silence"
    end = time.time() + 1.0
    while time.time() < end:
        time.sleep(0.02)
        drain()
    phase[0] = "sigterm"
    stop_file = out + ".stop"
    with open(out + ".ready", "w") as f:
        f.write("ready")
    end = time.time() + 15
    while time.time() < end and not os.path.exists(stop_file):
        time.sleep(0.02)
        drain()
    end = time.time() + 1.0
    while time.time() < end:
        time.sleep(0.02)
        drain()
    with open(out, "w") as f:
        json.dump({"frames": [t for t, _, _ in fs], "half": half, "commands": got}, f)


if __name__ == "__main__":
    main()
