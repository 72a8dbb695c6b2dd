#!/usr/bin/env python3
"""A foreign peer that plays a ROBOT running ROS 2 Jazzy with rmw_zenoh, for planloc's live-input
test and latency benchmark. It imports nothing from planloc: only eclipse-zenoh, rosbags, numpy.

It opens a zenoh session in `router` mode (a stand-in for rmw_zenohd, the robot's router) listening
on --listen, and:

1. subscribes to what planloc publishes back, on the exact rmw_zenoh keys with the Jazzy type
   hashes (a wrong hash in planloc's output means nothing arrives): /planloc/pose, /tf,
   /diagnostics and /planloc/<camera>/labels, decoding each with rosbags;
2. declares one publisher per topic of --bag (an AdvancedPublisher with a cache for the
   transient-local /tf_static), liveliness tokens as rmw_zenoh would (one NN node `bag_player`, one
   MP per topic), and puts every /tf_static message into its cache;
3. optionally waits until a subscription (MS token) for --wait-subscriber shows up in the graph, so
   planloc joins late and has to fetch /tf_static from the cache;
4. plays the bag in log-time order at --rate times the recorded pace, each message deserialised and
   serialised again as CDR, with rmw_zenoh's 33-byte attachment (sequence number, source
   timestamp, GID); optionally sends one /initialpose after scan K;
5. keeps listening --linger seconds, then exits 0.

Everything observed goes to --out as JSON lines (one object a line, field "kind" says which):
  ready, subscriber_found, scan_published, initialpose_published, played, pose, tf, diagnostics,
  labels, error. /tf messages this peer published itself are not recorded.

Exit status: 0 done, 2 bad arguments or bag, 3 no subscriber for --wait-subscriber in time,
4 playing took longer than --play-timeout.

Usage:
  python3 tests/python/ros2_zenoh_peer.py --bag SIM/drive-0 --listen tcp/127.0.0.1:17447 \\
      --out peer.jsonl [--domain 0] [--rate 1.0] [--wait-subscriber /lidar/points] \\
      [--wait-timeout 60] [--initialpose-at K [--initialpose-offset DX,DY,DYAW_DEG]] \\
      [--linger 3] [--topics-exclude /tf,/ground_truth/pose]
"""

import argparse
import hashlib
import json
import math
import struct
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh
import zenoh.ext
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)
ADMIN_SPACE = "@ros2_lv"
NODE_NAME = "bag_player"
LIDAR_TOPIC = "/lidar/points"
GT_POSE_TOPIC = "/ground_truth/pose"
TF_STATIC_TOPIC = "/tf_static"
INITIALPOSE_TOPIC = "/initialpose"
POSE_COV_TYPE = "geometry_msgs/msg/PoseWithCovarianceStamped"
# Liveliness QoS chunks as rmw_zenoh writes them (fields equal to its default are left empty;
# its default is reliable, volatile, keep-last 42): ros2 bag play's default (depth 10), and
# /tf_static's transient-local keep-last 1.
QOS_DEFAULT = "::,10:,:,:,,"
QOS_TRANSIENT_LOCAL = ":1:,1:,:,:,,"
ATTACHMENT_LEN = 33
GID_LEN = 16
LIVELINESS_POLL_S = 0.2
LIVELINESS_GET_TIMEOUT_S = 1.0


# --- rmw_zenoh names ------------------------------------------------------------------------


def dds_type_name(ros_type: str) -> str:
    """`sensor_msgs/msg/PointCloud2` -> `sensor_msgs::msg::dds_::PointCloud2_`."""
    package, kind, name = ros_type.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def type_hash(ros_type: str) -> str:
    return TS.hash_rihs01(ros_type)


def topic_key(domain: int, topic: str, ros_type: str) -> str:
    return f"{domain}/{topic.strip('/')}/{dds_type_name(ros_type)}/{type_hash(ros_type)}"


def mangle(name: str) -> str:
    return name.replace("/", "%") if name else "%"


def node_token(domain: int, zid: str, nid: int) -> str:
    return f"{ADMIN_SPACE}/{domain}/{zid}/{nid}/{nid}/NN/%/%/{NODE_NAME}"


def entity_token(domain, zid, nid, eid, kind, topic, ros_type, qos) -> str:
    return (f"{ADMIN_SPACE}/{domain}/{zid}/{nid}/{eid}/{kind}/%/%/{NODE_NAME}/{mangle(topic)}/"
            f"{dds_type_name(ros_type)}/{type_hash(ros_type)}/{qos}")


# --- Output ---------------------------------------------------------------------------------


class Out:
    """JSON lines, written from the main thread and zenoh's callback threads."""

    def __init__(self, path: Path):
        self.lock = threading.Lock()
        self.file = path.open("w", encoding="utf-8")

    def write(self, obj: dict):
        line = json.dumps(obj, separators=(",", ":"))
        with self.lock:
            if not self.file.closed:
                self.file.write(line + "\n")
                self.file.flush()

    def close(self):
        with self.lock:
            self.file.close()


def log(msg: str):
    print(f"ros2_zenoh_peer: {msg}", file=sys.stderr, flush=True)


# --- Publishing -----------------------------------------------------------------------------


class RosPublisher:
    """One rmw_zenoh publisher: its key, GID and sequence number, and its liveliness token."""

    def __init__(self, session, domain, zid, eid, topic, ros_type, advanced_cache=0,
                 congestion=None):
        self.topic, self.ros_type = topic, ros_type
        self.key = topic_key(domain, topic, ros_type)
        qos = QOS_TRANSIENT_LOCAL if advanced_cache else QOS_DEFAULT
        self.token_key = entity_token(domain, zid, 0, eid, "MP", topic, ros_type, qos)
        self.gid = hashlib.sha256(self.token_key.encode()).digest()[:GID_LEN]
        self.seq = 0
        if advanced_cache:
            self.pub = zenoh.ext.declare_advanced_publisher(
                session, self.key, cache=zenoh.ext.CacheConfig(max_samples=advanced_cache),
                publisher_detection=True)
        else:
            kwargs = {"congestion_control": congestion} if congestion is not None else {}
            self.pub = session.declare_publisher(self.key, **kwargs)
        self.token = session.liveliness().declare_token(self.token_key)

    def put(self, msg):
        self.seq += 1
        attachment = struct.pack("<qqB", self.seq, time.time_ns(), GID_LEN) + self.gid
        payload = TS.serialize_cdr(msg, self.ros_type)
        self.pub.put(payload.tobytes(), attachment=attachment)

    def undeclare(self):
        for entity in (self.token, self.pub):
            try:
                entity.undeclare()
            except Exception:  # already gone with the session
                pass


# --- Decoding what planloc publishes --------------------------------------------------------


def stamp_ns(header) -> int:
    return header.stamp.sec * 10**9 + header.stamp.nanosec


def attachment_info(sample):
    """(attachment_ok, gid bytes or None)."""
    att = sample.attachment
    if att is None:
        return False, None
    raw = att.to_bytes()
    if len(raw) != ATTACHMENT_LEN or raw[16] != GID_LEN:
        return False, None
    seq = struct.unpack_from("<q", raw, 0)[0]
    return seq > 0, bytes(raw[17:])


def key_topic(key: str) -> str:
    """`0/planloc/cam0/labels/<type>/<hash>` -> `/planloc/cam0/labels`."""
    return "/" + "/".join(key.split("/")[1:-2])


def decode_pose(msg):
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    return {"kind": "pose", "stamp_ns": stamp_ns(msg.header), "frame_id": msg.header.frame_id,
            "position": [p.x, p.y, p.z], "orientation": [o.x, o.y, o.z, o.w],
            "covariance": [float(c) for c in msg.pose.covariance]}


def decode_tf(msg):
    lines = []
    for tf in msg.transforms:
        t, r = tf.transform.translation, tf.transform.rotation
        lines.append({"kind": "tf", "stamp_ns": stamp_ns(tf.header), "parent": tf.header.frame_id,
                      "child": tf.child_frame_id, "translation": [t.x, t.y, t.z],
                      "rotation": [r.x, r.y, r.z, r.w]})
    return lines


def decode_diagnostics(msg):
    status = []
    for s in msg.status:
        level = s.level
        level = int.from_bytes(level, "little") if isinstance(level, (bytes, bytearray)) else int(level)
        status.append({"level": level, "name": s.name, "message": s.message,
                       "hardware_id": s.hardware_id, "values": {kv.key: kv.value for kv in s.values}})
    return {"kind": "diagnostics", "stamp_ns": stamp_ns(msg.header), "status": status}


def label_counts(msg):
    """Pixel value -> count, for 8- and 16-bit single-channel images; None for others."""
    enc = msg.encoding.lower()
    if enc in ("mono8", "8uc1"):
        dtype = np.dtype("u1")
    elif enc in ("mono16", "16uc1"):
        dtype = np.dtype(">u2" if msg.is_bigendian else "<u2")
    else:
        return None
    data = np.asarray(msg.data, dtype=np.uint8)
    if msg.height == 0 or msg.width == 0:
        return {}
    if msg.step < msg.width * dtype.itemsize or data.size < msg.step * msg.height:
        raise ValueError(f"{data.size} bytes for {msg.height} rows of step {msg.step}")
    rows = data[: msg.step * msg.height].reshape(msg.height, msg.step)
    pixels = np.ascontiguousarray(rows[:, : msg.width * dtype.itemsize]).view(dtype)
    values, counts = np.unique(pixels, return_counts=True)
    return {str(int(v)): int(c) for v, c in zip(values, counts)}


def decode_labels(msg):
    return {"kind": "labels", "stamp_ns": stamp_ns(msg.header), "frame_id": msg.header.frame_id,
            "width": int(msg.width), "height": int(msg.height), "encoding": msg.encoding,
            "values": label_counts(msg)}


def make_callback(out: Out, ros_type: str, decode, own_gids: set):
    def on_sample(sample):
        recv = time.time_ns()
        key = str(sample.key_expr)
        try:
            ok, gid = attachment_info(sample)
            if gid is not None and gid in own_gids:
                return
            msg = TS.deserialize_cdr(sample.payload.to_bytes(), ros_type)
            lines = decode(msg)
            for fields in lines if isinstance(lines, list) else [lines]:
                line = {"kind": fields.pop("kind")}
                if line["kind"] == "labels":
                    line["topic"] = key_topic(key)
                line["recv_wall_ns"] = recv
                line.update(fields)
                line["attachment_ok"] = ok
                out.write(line)
        except Exception as exc:  # never crash a zenoh thread; say what failed
            out.write({"kind": "error", "topic": key_topic(key), "key": key,
                       "recv_wall_ns": recv, "reason": f"{type(exc).__name__}: {exc}"})
    return on_sample


# --- The bag --------------------------------------------------------------------------------


def register_bag_types(reader):
    """Types of the bag missing from the Jazzy typestore, from the bag's own definitions."""
    missing = {}
    for conn in reader.connections:
        if conn.msgtype in TS.fielddefs:
            continue
        msgdef = getattr(conn, "msgdef", None)
        data = getattr(msgdef, "data", None) or ""
        if not data:
            raise ValueError(f"{conn.topic}: type {conn.msgtype} unknown and the bag has no definition")
        missing.update(get_types_from_msg(data, conn.msgtype))
    if missing:
        TS.register(missing)


def parse_offset(text: str):
    try:
        dx, dy, dyaw = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"want DX,DY,DYAW_DEG, got {text!r}") from None
    return dx, dy, math.radians(dyaw)


def initial_pose(gt_poses, stamp, frame_stamp_msg, offset):
    """The ground-truth pose nearest `stamp`, moved by `offset` in the map frame, with the
    covariance a localiser's operator would give."""
    _, gt = min(gt_poses, key=lambda item: abs(item[0] - stamp))
    dx, dy, dyaw = offset
    p, o = gt.pose.position, gt.pose.orientation
    # Rotate by dyaw about the map's z axis: q' = q_yaw * q.
    qz, qw = math.sin(dyaw / 2), math.cos(dyaw / 2)
    x = qw * o.x - qz * o.y
    y = qw * o.y + qz * o.x
    z = qw * o.z + qz * o.w
    w = qw * o.w - qz * o.z
    norm = math.sqrt(x * x + y * y + z * z + w * w) or 1.0
    cov = np.zeros(36, dtype=np.float64)
    cov[0], cov[7], cov[35] = 0.25, 0.25, 0.07
    m = TS.types
    msg = m[POSE_COV_TYPE](
        header=m["std_msgs/msg/Header"](stamp=frame_stamp_msg, frame_id="map"),
        pose=m["geometry_msgs/msg/PoseWithCovariance"](
            pose=m["geometry_msgs/msg/Pose"](
                position=m["geometry_msgs/msg/Point"](x=p.x + dx, y=p.y + dy, z=p.z),
                orientation=m["geometry_msgs/msg/Quaternion"](
                    x=x / norm, y=y / norm, z=z / norm, w=w / norm)),
            covariance=cov))
    return msg


# --- Main -----------------------------------------------------------------------------------


def parse_args(argv):
    paragraphs = __doc__.split("\n\n")
    ap = argparse.ArgumentParser(
        description=paragraphs[0],
        epilog=next(p for p in paragraphs if p.startswith("Exit status")),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bag", required=True, type=Path, help="rosbag2 folder (the drive to play)")
    ap.add_argument("--listen", default="tcp/127.0.0.1:7447",
                    help="zenoh endpoint the router session listens on (default %(default)s)")
    ap.add_argument("--domain", type=int, default=0, help="ROS domain id (default 0)")
    ap.add_argument("--rate", type=float, default=1.0,
                    help="play at RATE times the recorded pace by log time; 0 = as fast as "
                    "possible (default 1.0)")
    ap.add_argument("--wait-subscriber", metavar="TOPIC",
                    help="before playing, wait for an MS liveliness token for TOPIC")
    ap.add_argument("--wait-timeout", type=float, default=60.0, metavar="S",
                    help="give up waiting after S seconds, exit 3 (default 60)")
    ap.add_argument("--initialpose-at", type=int, metavar="K",
                    help="after scan K (0-based count of /lidar/points) publish one /initialpose "
                    "from the ground-truth pose nearest that scan's stamp")
    ap.add_argument("--initialpose-offset", type=parse_offset, default=(0.0, 0.0, 0.0),
                    metavar="DX,DY,DYAW_DEG",
                    help="add this offset (metres, metres, degrees) to that pose (default 0,0,0)")
    ap.add_argument("--out", required=True, type=Path, help="JSON lines of everything observed")
    ap.add_argument("--linger", type=float, default=3.0, metavar="S",
                    help="keep subscribing S seconds after the last publication (default 3)")
    ap.add_argument("--topics-exclude", default="", metavar="T1,T2",
                    help="comma list of bag topics not to publish")
    ap.add_argument("--congestion", choices=("drop", "block"), default="drop",
                    help="congestion control of the volatile publishers: drop, as rmw_zenoh does "
                    "for keep-last QoS, or block (default %(default)s)")
    ap.add_argument("--play-timeout", type=float, default=3600.0, metavar="S",
                    help="stop playing after S seconds of wall time, exit 4 (default 3600)")
    args = ap.parse_args(argv)
    if args.rate < 0:
        ap.error("--rate must be >= 0")
    if args.wait_timeout < 0 or args.linger < 0 or args.play_timeout <= 0:
        ap.error("--wait-timeout and --linger must be >= 0, --play-timeout > 0")
    if args.initialpose_at is not None and args.initialpose_at < 0:
        ap.error("--initialpose-at must be >= 0")
    args.excluded = {"/" + t.strip().strip("/") for t in args.topics_exclude.split(",") if t.strip()}
    return args


def open_session(endpoint: str):
    config = zenoh.Config()
    config.insert_json5("mode", '"router"')
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    config.insert_json5("connect/endpoints", "[]")
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("timestamping/enabled", "true")
    return zenoh.open(config)


def find_subscriber(session, domain: int, topic: str):
    """The first MS token whose topic chunk is `topic` mangled, or None."""
    want = mangle("/" + topic.strip("/"))
    replies = session.liveliness().get(f"{ADMIN_SPACE}/{domain}/**",
                                       timeout=LIVELINESS_GET_TIMEOUT_S)
    for reply in replies:
        sample = reply.ok
        if sample is None:
            continue
        parts = str(sample.key_expr).split("/")
        if len(parts) > 9 and parts[5] == "MS" and parts[9] == want:
            return str(sample.key_expr)
    return None


def main(argv=None) -> int:
    args = parse_args(argv)
    if not (args.bag / "metadata.yaml").is_file():
        log(f"no rosbag2 folder at {args.bag}")
        return 2

    # First pass: topics, /tf_static and the ground-truth poses (small), the scan count.
    with Reader(args.bag) as reader:
        try:
            register_bag_types(reader)
        except Exception as exc:
            log(f"bag types: {exc}")
            return 2
        topics = {}
        for conn in reader.connections:
            if conn.topic in args.excluded:
                continue
            if topics.setdefault(conn.topic, conn.msgtype) != conn.msgtype:
                log(f"{conn.topic} has two types, {topics[conn.topic]} and {conn.msgtype}")
                return 2
        n_scans = sum(c.msgcount for c in reader.connections if c.topic == LIDAR_TOPIC)
        first = [c for c in reader.connections if c.topic in (TF_STATIC_TOPIC, GT_POSE_TOPIC)]
        tf_static, gt_poses = [], []
        for conn, _, raw in reader.messages(connections=first) if first else []:
            msg = TS.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == TF_STATIC_TOPIC:
                tf_static.append(msg)
            else:
                gt_poses.append((stamp_ns(msg.header), msg))
    if args.initialpose_at is not None:
        if LIDAR_TOPIC not in topics or args.initialpose_at >= n_scans:
            played_scans = n_scans if LIDAR_TOPIC in topics else 0
            log(f"--initialpose-at {args.initialpose_at}: K must be below the {played_scans} "
                f"scans played")
            return 2
        if not gt_poses:
            log(f"--initialpose-at needs {GT_POSE_TOPIC} in the bag")
            return 2

    out = Out(args.out)
    entities = []
    try:
        with open_session(args.listen) as session:
            zid = str(session.zid())
            congestion = (zenoh.CongestionControl.BLOCK if args.congestion == "block"
                          else zenoh.CongestionControl.DROP)
            own_gids = set()

            # Subscriptions first, so nothing planloc says is missed.
            subs = []
            planloc_topics = [
                ("/planloc/pose", POSE_COV_TYPE, decode_pose),
                ("/tf", "tf2_msgs/msg/TFMessage", decode_tf),
                ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", decode_diagnostics),
                # Any camera name, including one with slashes (`planloc/left/color/labels`).
                ("/planloc/**/labels", "sensor_msgs/msg/Image", decode_labels),
            ]
            for topic, ros_type, decode in planloc_topics:
                key = topic_key(args.domain, topic, ros_type)
                subs.append(session.declare_subscriber(
                    key, make_callback(out, ros_type, decode, own_gids)))

            # The node, one publisher per topic, /tf_static into its cache.
            node = session.liveliness().declare_token(node_token(args.domain, zid, 0))
            pubs, eid = {}, 1
            for topic in sorted(topics):
                cache = max(1, len(tf_static)) if topic == TF_STATIC_TOPIC else 0
                pubs[topic] = RosPublisher(session, args.domain, zid, eid, topic, topics[topic],
                                           advanced_cache=cache, congestion=congestion)
                entities.append(pubs[topic])
                own_gids.add(pubs[topic].gid)
                eid += 1
            initialpose_pub = None
            if args.initialpose_at is not None:
                initialpose_pub = RosPublisher(session, args.domain, zid, eid, INITIALPOSE_TOPIC,
                                               POSE_COV_TYPE, congestion=congestion)
                entities.append(initialpose_pub)
                own_gids.add(initialpose_pub.gid)
            published = 0
            if TF_STATIC_TOPIC in pubs:
                for msg in tf_static:
                    pubs[TF_STATIC_TOPIC].put(msg)
                    published += 1
            out.write({"kind": "ready", "zid": zid, "listen": args.listen, "domain": args.domain,
                       "topics": {t: pubs[t].key for t in sorted(pubs)}})
            log(f"router {zid} listening on {args.listen}, {len(pubs)} topics")

            if args.wait_subscriber:
                found, deadline = None, time.monotonic() + args.wait_timeout
                polls = int(args.wait_timeout / LIVELINESS_POLL_S) + 2
                for _ in range(polls):
                    found = find_subscriber(session, args.domain, args.wait_subscriber)
                    if found or time.monotonic() >= deadline:
                        break
                    time.sleep(LIVELINESS_POLL_S)
                if not found:
                    log(f"no subscriber for {args.wait_subscriber} within {args.wait_timeout} s")
                    out.write({"kind": "error", "topic": args.wait_subscriber,
                               "reason": f"no subscriber within {args.wait_timeout} s"})
                    return 3
                out.write({"kind": "subscriber_found", "topic": args.wait_subscriber,
                           "token": found, "wall_ns": time.time_ns()})
                log(f"subscriber found: {found}")
                time.sleep(0.5)

            # Play, in log-time order, paced by log time.
            scans, t0_log, t0_wall, truncated = 0, None, time.monotonic(), False
            play_deadline = t0_wall + args.play_timeout
            with Reader(args.bag) as reader:
                conns = [c for c in reader.connections if c.topic in pubs
                         and c.topic != TF_STATIC_TOPIC]
                # rosbags reads every connection when given none: play nothing then.
                for conn, logtime, raw in reader.messages(connections=conns) if conns else []:
                    if t0_log is None:  # the pace counts from the first message, not the open
                        t0_log, t0_wall = logtime, time.monotonic()
                    if args.rate > 0:
                        target = t0_wall + (logtime - t0_log) / 1e9 / args.rate
                        if target > play_deadline:
                            truncated = True
                            break
                        delay = target - time.monotonic()
                        if delay > 0:
                            time.sleep(delay)
                    if time.monotonic() > play_deadline:
                        truncated = True
                        break
                    msg = TS.deserialize_cdr(raw, conn.msgtype)
                    pubs[conn.topic].put(msg)
                    published += 1
                    if conn.topic != LIDAR_TOPIC:
                        continue
                    out.write({"kind": "scan_published", "index": scans,
                               "stamp_ns": stamp_ns(msg.header), "wall_ns": time.time_ns()})
                    if scans == args.initialpose_at and initialpose_pub is not None:
                        pose = initial_pose(gt_poses, stamp_ns(msg.header), msg.header.stamp,
                                            args.initialpose_offset)
                        initialpose_pub.put(pose)
                        p, o = pose.pose.pose.position, pose.pose.pose.orientation
                        out.write({"kind": "initialpose_published", "scan_index": scans,
                                   "stamp_ns": stamp_ns(pose.header), "wall_ns": time.time_ns(),
                                   "position": [p.x, p.y, p.z],
                                   "orientation": [o.x, o.y, o.z, o.w]})
                    scans += 1
            played = {"kind": "played", "messages": published, "scans": scans}
            if truncated:
                played["truncated"] = True
            out.write(played)
            log(f"played {published} messages, {scans} scans{' (truncated)' if truncated else ''}")
            time.sleep(args.linger)
            for entity in entities:
                entity.undeclare()
            for entity in [node, *subs]:
                entity.undeclare()
            return 4 if truncated else 0
    finally:
        out.close()


if __name__ == "__main__":
    sys.exit(main())
