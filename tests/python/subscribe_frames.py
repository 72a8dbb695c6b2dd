"""A foreign peer: eclipse-zenoh subscribes to a robot's pseudolabel frames, cbor2 decodes
them and Pillow opens their PNGs. Prints "ready" once subscribed, then one JSON summary.

usage: subscribe_frames.py ENDPOINT FLEET COUNT TIMEOUT_SECS
"""

import io
import json
import sys
import threading

import cbor2
import zenoh
from PIL import Image

endpoint, fleet, count, timeout = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
config = zenoh.Config()
config.insert_json5("mode", '"peer"')
config.insert_json5("connect/endpoints", json.dumps([endpoint]))
config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
config.insert_json5("scouting/multicast/enabled", "false")
config.insert_json5("scouting/gossip/enabled", "false")

frames = []
done = threading.Event()


def on_sample(sample):
    frame = cbor2.loads(sample.payload.to_bytes())
    rgb = Image.open(io.BytesIO(frame["rgb_png"]))
    labels = Image.open(io.BytesIO(frame["label_png"]))
    frames.append(
        {
            "key": str(sample.key_expr),
            "encoding": str(sample.encoding),
            "schema": frame["schema"],
            "robot": frame["robot"],
            "seq": frame["seq"],
            "camera": frame["camera"],
            "rgb_mode": rgb.mode,
            "rgb_size": list(rgb.size),
            "label_mode": labels.mode,
            "label_values": sorted(set(labels.getdata())),
        }
    )
    if len(frames) >= count:
        done.set()


with zenoh.open(config) as session:
    subscriber = session.declare_subscriber(f"planloc/{fleet}/env/*/robot/*/pseudolabel/*", on_sample)
    print("ready", flush=True)
    done.wait(timeout)
    print(json.dumps({"frames": frames[:count]}), flush=True)
