"""Independent decode of `drive predict --overlay`'s Foxglove topics with
mcap-ros2-support, from the schema text in the file alone: prints one JSON
object per /drive/annotations message (log time, each line strip's point
count and bounds, the texts) and per /drive/overlay/left message (format,
stamp, bytes).

    python annotations_check.py PRED.mcap
"""

import json
import sys

try:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
except ImportError as e:
    print(f"needs mcap and mcap-ros2-support: {e}")
    sys.exit(77)

with open(sys.argv[1], "rb") as f:
    for _, ch, m, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
        topics=["/drive/annotations", "/drive/overlay/left"]
    ):
        if ch.topic == "/drive/annotations":
            strips = [
                {"type": p.type, "n": len(p.points), "xs": [q.x for q in p.points], "ys": [q.y for q in p.points], "rgba": [p.outline_color.r, p.outline_color.g, p.outline_color.b, p.outline_color.a]}
                for p in msg.points
            ]
            print(json.dumps({"topic": ch.topic, "log_time": m.log_time, "strips": strips, "texts": [t.text for t in msg.texts], "circles": len(msg.circles)}))
        else:
            t = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            print(json.dumps({"topic": ch.topic, "log_time": m.log_time, "stamp": t, "format": msg.format, "bytes": len(msg.data)}))
