#!/usr/bin/env python3
"""Decode every message of MCAP runs with the independent Python readers
(`mcap` + `mcap-ros2-support`), as Foxglove and ROS 2 tools would.

Usage: mcap_independent.py FILE.mcap [...]
       mcap_independent.py --predicted PRED.mcap
Exits 0 and prints a summary line per file; exits 77 (skip) when the
readers are not installed; anything else is a failure. With --predicted
it decodes every message of a `drive predict` output and prints the
/drive/predicted/* messages as JSON: {topic: [[log_time, value], ...]}.
"""
import json
import sys

try:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
except ImportError as e:  # pragma: no cover
    print(f"SKIP: python mcap readers not installed ({e})")
    sys.exit(77)

EXPECT = {
    "/camera/left/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
    "/camera/right/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
    "/car/steering": "std_msgs/msg/Float32",
    "/car/motor": "std_msgs/msg/Float32",
    "/car/mode": "std_msgs/msg/UInt8",
    "/imu/data": "sensor_msgs/msg/Imu",
    "/car/wheel_speed": "std_msgs/msg/Float32",
}


def check(path):
    counts = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        assert header.profile == "ros2", header.profile
        summary = reader.get_summary()
        topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert topics == EXPECT, topics
        for c in summary.channels.values():
            assert c.message_encoding == "cdr"
            assert summary.schemas[c.schema_id].encoding == "ros2msg"
        last = {}
        for schema, channel, message, ros in reader.iter_decoded_messages():
            t = channel.topic
            counts[t] = counts.get(t, 0) + 1
            if schema.name == "sensor_msgs/msg/CompressedImage":
                assert ros.format == "jpeg", ros.format
                data = bytes(ros.data)
                assert data[:2] == b"\xff\xd8" and data[-2:] == b"\xff\xd9", "not a JPEG"
                stamp = ros.header.stamp.sec * 10**9 + ros.header.stamp.nanosec
                assert stamp == message.log_time, (stamp, message.log_time)
            elif t in ("/car/steering", "/car/motor"):
                assert 0.0 <= ros.data <= 99.0, (t, ros.data)
            elif t == "/car/mode":
                assert ros.data in (0, 1, 2), ros.data
            elif t == "/imu/data":
                assert abs(ros.linear_acceleration.z - 9.81) < 1e-6
            assert message.log_time >= last.get(t, 0), f"{t} goes back in time"
            last[t] = message.log_time
    n = counts["/camera/left/image_raw/compressed"]
    assert all(v == n for v in counts.values()), counts
    total = sum(counts.values())
    print(f"{path}: decoded {total} messages on {len(counts)} topics, {n} stereo frames")
    return total


def predicted(path):
    out = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        for schema, channel, message, ros in reader.iter_decoded_messages():
            if channel.topic.startswith("/drive/predicted/"):
                assert schema.name == "std_msgs/msg/Float32", schema.name
                out.setdefault(channel.topic, []).append([message.log_time, ros.data])
    print(json.dumps(out))


def main():
    if len(sys.argv) == 3 and sys.argv[1] == "--predicted":
        predicted(sys.argv[2])
        return
    if len(sys.argv) < 2:
        print(__doc__)
        sys.exit(2)
    total = sum(check(p) for p in sys.argv[1:])
    print(f"OK: {total} messages decoded by mcap-ros2-support")


if __name__ == "__main__":
    main()
