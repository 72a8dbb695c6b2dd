#!/usr/bin/env python3
"""Opens a rosbag2 MCAP bag with two independent readers and prints what they see as JSON.

Usage: read_bag.py BAG_DIR

1. Python `rosbags` (AnyReader, which parses the bag's own ros2msg schemas): per topic its
   type, message count and the durability of its recorded QoS (what `ros2 bag play` offers); whether each schema parses to the same types as the ROS 2 Humble
   typestore; whether rosbags re-serialises every message to the exact bytes in the bag; the
   first PointCloud2's, Image's and Marker's shape.
2. Python `mcap` (make_reader): the profile, schema encodings and message encodings.

Exits non-zero (with the JSON still printed) if a schema or a re-serialisation disagrees.
"""

import json
import sys
from pathlib import Path

from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore, get_types_from_msg


def read_with_rosbags(bag_dir: Path) -> dict:
    humble = get_typestore(Stores.ROS2_HUMBLE)
    out: dict = {"topics": {}, "point_cloud2": None, "image": None, "marker": None}
    with AnyReader([bag_dir], default_typestore=humble) as reader:
        for conn in reader.connections:
            # The bag's schema, parsed by rosbags, against ROS 2 Humble's own definitions.
            parsed = get_types_from_msg(conn.msgdef.data, conn.msgtype)
            mismatched = sorted(
                name for name, fields in parsed.items() if humble.fielddefs.get(name) != fields
            )
            out["topics"][conn.topic] = {
                "msgtype": conn.msgtype,
                "message_count": conn.msgcount,
                "schema_types": sorted(parsed),
                "schema_mismatches_humble": mismatched,
                "rihs01_matches_humble": reader.typestore.hash_rihs01(conn.msgtype)
                == humble.hash_rihs01(conn.msgtype),
                "messages_read": 0,
                "reserialized_identical": True,
                # Empty: no profile recorded, so a replay offers rosbag2's defaults (volatile).
                "durability": [q.durability.name for q in conn.ext.offered_qos_profiles],
            }
        for conn, _timestamp, rawdata in reader.messages():
            topic = out["topics"][conn.topic]
            msg = reader.deserialize(rawdata, conn.msgtype)
            topic["messages_read"] += 1
            again = bytes(humble.serialize_cdr(msg, conn.msgtype))
            topic["reserialized_identical"] &= again == bytes(rawdata)
            if conn.msgtype == "sensor_msgs/msg/PointCloud2" and out["point_cloud2"] is None:
                out["point_cloud2"] = {
                    "topic": conn.topic,
                    "width": msg.width,
                    "height": msg.height,
                    "point_step": msg.point_step,
                    "len_data": len(msg.data),
                    "fields": [f.name for f in msg.fields],
                }
            if conn.msgtype == "visualization_msgs/msg/Marker" and out["marker"] is None:
                out["marker"] = {"topic": conn.topic, "type": msg.type, "points": len(msg.points),
                                 "frame_id": msg.header.frame_id}
            if conn.msgtype == "sensor_msgs/msg/Image" and out["image"] is None:
                out["image"] = {
                    "topic": conn.topic,
                    "width": msg.width,
                    "height": msg.height,
                    "encoding": msg.encoding,
                    "len_data": len(msg.data),
                }
    return out


def read_with_mcap(bag_dir: Path) -> dict:
    mcaps = sorted(bag_dir.glob("*.mcap"))
    out: dict = {"files": [p.name for p in mcaps]}
    for path in mcaps:
        with path.open("rb") as f:
            reader = make_reader(f)
            header = reader.get_header()
            summary = reader.get_summary()
            count = sum(1 for _ in reader.iter_messages())
        out[path.name] = {
            "profile": header.profile,
            "library": header.library,
            "schema_encodings": sorted({s.encoding for s in summary.schemas.values()}),
            "message_encodings": sorted({c.message_encoding for c in summary.channels.values()}),
            "chunk_compression": sorted({c.compression for c in summary.chunk_indexes}),
            "message_count": count,
        }
    return out


def main() -> int:
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    bag_dir = Path(sys.argv[1])
    result = {"rosbags": read_with_rosbags(bag_dir), "mcap": read_with_mcap(bag_dir)}
    print(json.dumps(result, indent=2, sort_keys=True))
    topics = result["rosbags"]["topics"].values()
    ok = all(
        not t["schema_mismatches_humble"]
        and t["rihs01_matches_humble"]
        and t["reserialized_identical"]
        and t["messages_read"] == t["message_count"]
        for t in topics
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
