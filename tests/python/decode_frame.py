"""Decodes a planloc pseudolabel frame with cbor2, a CBOR library no one here wrote, and prints
its fields as JSON so the Rust test can compare them with what it encoded."""
import json
import sys

import cbor2

with open(sys.argv[1], "rb") as f:
    frame = cbor2.load(f)

print(json.dumps({
    "schema": frame["schema"],
    "robot": frame["robot"],
    "incarnation": frame["incarnation"],
    "seq": frame["seq"],
    "floorplan": frame["floorplan"],
    "stamp_ns": frame["stamp_ns"],
    "camera": frame["camera"],
    "translation_m": frame["map_from_camera"]["translation_m"],
    "rotation_xyzw": frame["map_from_camera"]["rotation_xyzw"],
    "model_version": frame["model_version"],
    "rgb_png_is_bytes": isinstance(frame["rgb_png"], bytes),
    "rgb_png_len": len(frame["rgb_png"]),
    "label_png_signature": frame["label_png"][:8].hex(),
    "label_png_len": len(frame["label_png"]),
    "fields": sorted(frame.keys()),
}))
