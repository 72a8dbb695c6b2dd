#!/usr/bin/env python3
"""Rewrites a bag recorded by `planloc sim` into the layout a real robot's bag has, so a test can
check that planloc reads real layouts and gets the same answers as from the sim's own bag.

Usage: python3 tests/python/real_layout_bag.py SIM_BAG_DIR OUT_BAG_DIR
           [--storage sqlite3|mcap] [--image-format jpeg|png] [--jpeg-quality 95]
           [--rosbag2-version 8|9]
           [--keep-ground-truth]
Needs the packages of tests/python/requirements.txt (rosbags, which brings numpy; pillow).
OUT_BAG_DIR must not exist yet. Check the result with tests/python/check_real_layout_bag.py.

What changes (every message keeps its log time and header stamp; written in log-time order):
- /lidar/points (frame lidar) -> /ouster/points (frame os_lidar), an Ouster driver's layout:
  x, y, z float64, intensity float32, t uint32 (0: the sim's sweep is instantaneous),
  reflectivity uint16 (0), 2 bytes padding; point_step 36. No ring, no gt_label.
- camK -> camera/color, left/color, right/color: /NAME/image_raw/compressed (JPEG, or PNG
  with --image-format png: lossless, so labels must come out exactly as from the sim's bag),
  /NAME/camera_info as rational_polynomial (the plumb_bob coefficients, k4 = k5 = k6 = 0).
- /tf_static: one message per broadcaster (base_link -> os_lidar; per camera os_lidar ->
  X_link -> X_optical_frame, composing exactly to the sim's lidar -> camK_optical), all at the
  bag's start, on a transient-local, reliable connection as `ros2 bag record` stores it.
- /tf: odom -> base_link from the ground truth (odom = map) at every scan stamp and midway
  between scans.
- /ground_truth/* dropped, unless --keep-ground-truth (then labels move to
  /ground_truth/NAME/labels and /ground_truth/pose is kept as it is).
"""

import argparse
import heapq
import io
import shutil
import sys
from pathlib import Path

import numpy as np
from PIL import Image as PilImage
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2 import writer as rosbags_writer
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types

# Sim camera -> (real camera name, its *_link frame, its optical frame).
CAMERAS = {
    "cam0": ("camera/color", "camera_link", "camera_color_optical_frame"),
    "cam1": ("left/color", "left_link", "left_color_optical_frame"),
    "cam2": ("right/color", "right_link", "right_color_optical_frame"),
}
LIDAR_FRAME = "os_lidar"
# base_link -> os_lidar: any fixed rigid transform; a mast 0.45 m up, slightly turned.
BASE_FROM_LIDAR = (np.array([0.0, 0.0, np.sin(0.01), np.cos(0.01)]), np.array([0.12, 0.0, 0.45]))
# camera_link (x forward, y left, z up) -> optical (z forward, x right, y down), as ROS does it.
LINK_FROM_OPTICAL = (np.array([-0.5, 0.5, -0.5, 0.5]), np.zeros(3))

# What rosbag2 stores for a publisher's offered QoS: history and depth are not discoverable
# (UNKNOWN, 0); "infinite" durations are rmw's (2^31 - 1 s, 2^32 - 1 ns).
INFINITE = QosTime(2147483647, 4294967295)


def offered_qos(durability: QosDurability) -> list[Qos]:
    return [
        Qos(QosHistory.UNKNOWN, 0, QosReliability.RELIABLE, durability, INFINITE, INFINITE,
            QosLiveliness.AUTOMATIC, INFINITE, False)
    ]


def rosbag2_qos_yaml(profiles: list[Qos]) -> str:
    """QoS profiles as rosbag2 (Humble, Iron: metadata version <= 8) writes them: yaml-cpp's
    block style in rosbag2's key order, enums as numbers."""
    def time(t: QosTime) -> str:
        return f"\n    sec: {t.sec}\n    nsec: {t.nsec}"

    return "\n".join(
        f"- history: {q.history.value}\n  depth: {q.depth}\n  reliability: {q.reliability.value}"
        f"\n  durability: {q.durability.value}\n  deadline:{time(q.deadline)}"
        f"\n  lifespan:{time(q.lifespan)}\n  liveliness: {q.liveliness.value}"
        f"\n  liveliness_lease_duration:{time(q.liveliness_lease_duration)}"
        f"\n  avoid_ros_namespace_conventions: {str(q.avoid_ros_namespace_conventions).lower()}"
        for q in profiles
    )


# rosbags takes Qos tuples, not a string, and for version 8 dumps them in flow style with sorted
# keys ("deadline: {nsec: .., sec: ..}"), which no rosbag2 writes: have it write rosbag2's text.
assert hasattr(rosbags_writer, "dump_qos_v8"), "rosbags changed: see rosbag2_qos_yaml"
rosbags_writer.dump_qos_v8 = rosbag2_qos_yaml

LATCHED_QOS = offered_qos(QosDurability.TRANSIENT_LOCAL)  # tf2's StaticTransformBroadcaster
DEFAULT_QOS = offered_qos(QosDurability.VOLATILE)  # a publisher with rclcpp's defaults

# The real layout's point: PointField datatypes FLOAT64 = 8, FLOAT32 = 7, UINT32 = 6, UINT16 = 4.
OUSTER_FIELDS = [("x", 0, 8), ("y", 8, 8), ("z", 16, 8), ("intensity", 24, 7), ("t", 28, 6),
                 ("reflectivity", 32, 4)]
OUSTER_POINT = np.dtype({
    "names": [f[0] for f in OUSTER_FIELDS],
    "formats": ["<f8", "<f8", "<f8", "<f4", "<u4", "<u2"],
    "offsets": [f[1] for f in OUSTER_FIELDS],
    "itemsize": 36,
})


class UsageError(Exception):
    """A problem with the arguments or the input bag: exit 2 with its message."""


# --- Rigid transforms as (quaternion x, y, z, w; translation) -------------------------------


def qmul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ])


def qconj(q):
    return np.array([-q[0], -q[1], -q[2], q[3]])


def rotate(q, v):
    return qmul(qmul(q, np.append(v, 0.0)), qconj(q))[:3]


def compose(a, b):
    """a_from_b * b_from_c = a_from_c."""
    return qmul(a[0], b[0]), a[1] + rotate(a[0], b[1])


def inverse(a):
    q = qconj(a[0])
    return q, -rotate(q, a[1])


def rotation_matrix(q):
    return np.column_stack([rotate(q, axis) for axis in np.eye(3)])


def same_transform(a, b, tol=1e-9) -> bool:
    # Matrices, not quaternions: q and -q are the same rotation.
    return bool(np.allclose(rotation_matrix(a[0]), rotation_matrix(b[0]), rtol=0, atol=tol)
                and np.allclose(a[1], b[1], rtol=0, atol=tol))


def slerp(q0, q1, s):
    dot = float(np.dot(q0, q1))
    if dot < 0.0:  # the short way round
        q1, dot = -q1, -dot
    if dot > 0.9995:  # nearly equal: lerp avoids dividing by sin(~0)
        q = q0 + s * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(dot)
    return (np.sin((1 - s) * theta) * q0 + np.sin(s * theta) * q1) / np.sin(theta)


def from_msg(tf):
    """A geometry_msgs Transform or Pose as (q, t)."""
    if hasattr(tf, "rotation"):
        rot, pos = tf.rotation, tf.translation
    else:
        rot, pos = tf.orientation, tf.position
    return np.array([rot.x, rot.y, rot.z, rot.w]), np.array([pos.x, pos.y, pos.z])


# --- Message builders -----------------------------------------------------------------------


def stamp(ns: int):
    return T["builtin_interfaces/msg/Time"](ns // 10**9, ns % 10**9)


def stamp_ns(header) -> int:
    return header.stamp.sec * 10**9 + header.stamp.nanosec


def header(ns: int, frame: str):
    return T["std_msgs/msg/Header"](stamp(ns), frame)


def transform_stamped(ns: int, parent: str, child: str, tf):
    (qx, qy, qz, qw), (x, y, z) = tf
    return T["geometry_msgs/msg/TransformStamped"](
        header(ns, parent),
        child,
        T["geometry_msgs/msg/Transform"](
            T["geometry_msgs/msg/Vector3"](float(x), float(y), float(z)),
            T["geometry_msgs/msg/Quaternion"](float(qx), float(qy), float(qz), float(qw)),
        ),
    )


def tf_message(transforms):
    return T["tf2_msgs/msg/TFMessage"](list(transforms))


def ouster_cloud(sim):
    """The sim's cloud as an Ouster driver lays it out: same points, same order."""
    fields = {f.name: f for f in sim.fields}
    for name in ("x", "y", "z", "intensity"):
        if name not in fields or fields[name].datatype != 7:
            raise UsageError(f"sim cloud: field {name!r} missing or not float32")
    n = sim.width * sim.height
    raw = np.frombuffer(bytes(sim.data), dtype=np.uint8).reshape(n, sim.point_step)
    points = np.zeros(n, dtype=OUSTER_POINT)  # t, reflectivity and padding stay 0
    for name in ("x", "y", "z", "intensity"):
        off = fields[name].offset
        # float32 -> float64 is exact, so every value is the sim's, bit for bit.
        points[name] = raw[:, off:off + 4].copy().view("<f4")[:, 0]
    point_fields = [T["sensor_msgs/msg/PointField"](name, off, datatype, 1)
                    for name, off, datatype in OUSTER_FIELDS]
    return T["sensor_msgs/msg/PointCloud2"](
        header(stamp_ns(sim.header), LIDAR_FRAME), 1, n, point_fields, False, OUSTER_POINT.itemsize,
        OUSTER_POINT.itemsize * n, np.frombuffer(points.tobytes(), dtype=np.uint8), False)


def compressed_image(sim, frame: str, image_format: str, quality: int):
    if sim.encoding != "rgb8":
        raise UsageError(f"sim image: encoding {sim.encoding!r}, expected rgb8")
    rows = np.frombuffer(bytes(sim.data), dtype=np.uint8).reshape(sim.height, sim.step)
    rgb = rows[:, :sim.width * 3].reshape(sim.height, sim.width, 3)  # drop any row padding
    encoded = io.BytesIO()
    if image_format == "png":
        PilImage.fromarray(rgb, "RGB").save(encoded, "PNG")
    else:
        PilImage.fromarray(rgb, "RGB").save(encoded, "JPEG", quality=quality)
    # image_transport's format string for an rgb8 image sent through compressed/jpeg (or png).
    return T["sensor_msgs/msg/CompressedImage"](
        header(stamp_ns(sim.header), frame), f"rgb8; {image_format} compressed bgr8",
        np.frombuffer(encoded.getvalue(), dtype=np.uint8))


def rational_camera_info(sim, frame: str):
    if sim.distortion_model != "plumb_bob" or len(sim.d) != 5:
        raise UsageError(f"sim camera_info: {sim.distortion_model!r} with {len(sim.d)} "
                         "coefficients, expected plumb_bob with 5")
    # [k1 k2 p1 p2 k3] + k4 = k5 = k6 = 0 is plumb_bob exactly, in OpenCV's 8-term model.
    d = np.concatenate([np.asarray(sim.d, dtype=np.float64), np.zeros(3)])
    return T["sensor_msgs/msg/CameraInfo"](
        header(stamp_ns(sim.header), frame), sim.height, sim.width, "rational_polynomial", d,
        sim.k, sim.r, sim.p, sim.binning_x, sim.binning_y, sim.roi)


def relabelled(sim, frame: str):
    return T["sensor_msgs/msg/Image"](
        header(stamp_ns(sim.header), frame), sim.height, sim.width, sim.encoding,
        sim.is_bigendian, sim.step, sim.data)


# --- The two passes -------------------------------------------------------------------------


def survey(reader):
    """First pass: the bag's start, the sim's lidar -> camK_optical, the ground truth at each
    scan stamp (what /tf_static and /tf are made from)."""
    lidar_from_optical, poses, scans = {}, {}, []
    for conn, _, raw in reader.messages():
        if conn.topic == "/tf_static":
            for tf in TS.deserialize_cdr(raw, conn.msgtype).transforms:
                cam = tf.child_frame_id.removesuffix("_optical")
                if tf.header.frame_id == "lidar" and cam in CAMERAS:
                    lidar_from_optical[cam] = from_msg(tf.transform)
        elif conn.topic == "/ground_truth/pose":
            msg = TS.deserialize_cdr(raw, conn.msgtype)
            poses[stamp_ns(msg.header)] = from_msg(msg.pose)
        elif conn.topic == "/lidar/points":
            scans.append(stamp_ns(TS.deserialize_cdr(raw, conn.msgtype).header))
    missing = sorted(set(CAMERAS) - set(lidar_from_optical))
    if missing:
        raise UsageError(f"/tf_static has no lidar -> *_optical for {', '.join(missing)}")
    unposed = [s for s in scans if s not in poses]
    if unposed:
        raise UsageError(f"{len(unposed)} scans have no /ground_truth/pose at their stamp")
    return reader.start_time, lidar_from_optical, [(s, poses[s]) for s in scans]


def static_messages(start: int, lidar_from_optical):
    """One TFMessage per broadcaster, as a real robot's drivers each publish their own."""
    yield tf_message([transform_stamped(start, "base_link", LIDAR_FRAME, BASE_FROM_LIDAR)])
    for cam, (_, link, optical) in CAMERAS.items():
        lidar_from_link = compose(lidar_from_optical[cam], inverse(LINK_FROM_OPTICAL))
        hops = compose(lidar_from_link, LINK_FROM_OPTICAL)
        assert same_transform(hops, lidar_from_optical[cam]), \
            f"{cam}: the two hops do not compose to the sim's lidar -> {cam}_optical"
        yield tf_message([transform_stamped(start, LIDAR_FRAME, link, lidar_from_link),
                          transform_stamped(start, link, optical, LINK_FROM_OPTICAL)])


def odometry(scans):
    """(stamp, odom_from_base) at each scan and midway between consecutive scans."""
    base_from_lidar_inv = inverse(BASE_FROM_LIDAR)
    odom = [(s, compose(map_from_lidar, base_from_lidar_inv)) for s, map_from_lidar in scans]
    for (s0, (q0, t0)), (s1, (q1, t1)) in zip(odom, odom[1:]):
        yield s0, (q0, t0)
        if s1 - s0 < 2:  # no nanosecond strictly between them
            continue
        mid = (s0 + s1) // 2
        f = (mid - s0) / (s1 - s0)
        yield mid, (slerp(q0, q1, f), t0 + f * (t1 - t0))
    if odom:
        yield odom[-1]


def routes(args):
    """Sim topic -> (real topic, what turns the sim's message into the real one)."""
    quality = args.jpeg_quality
    table = {"/lidar/points": ("/ouster/points", ouster_cloud)}
    for cam, (name, _, frame) in CAMERAS.items():
        table[f"/{cam}/image_raw"] = (
            f"/{name}/image_raw/compressed",
            lambda m, f=frame: compressed_image(m, f, args.image_format, quality))
        table[f"/{cam}/camera_info"] = (
            f"/{name}/camera_info", lambda m, f=frame: rational_camera_info(m, f))
        if args.keep_ground_truth:
            # The label mask lies in the renamed camera's optical frame, as the image does.
            table[f"/ground_truth/{cam}/labels"] = (
                f"/ground_truth/{name}/labels", lambda m, f=frame: relabelled(m, f))
    if args.keep_ground_truth:
        table["/ground_truth/pose"] = ("/ground_truth/pose", lambda m: m)
    return table


def convert(reader, args):
    """Second pass, streaming: (log time, topic, message) for every converted sim message.
    Topics without a route (the sim's /tf_static, ground truth unless kept) are left out."""
    table, last = routes(args), None
    for conn, logtime, raw in reader.messages():
        if last is not None and logtime < last:
            raise UsageError(f"{conn.topic}: input not in log-time order at {logtime}")
        last = logtime
        if conn.topic in table:
            topic, make = table[conn.topic]
            yield logtime, topic, make(TS.deserialize_cdr(raw, conn.msgtype))


# Output topics: type and offered QoS, in the order the connections are added.
def output_topics(keep_gt: bool):
    topics = {
        "/tf_static": ("tf2_msgs/msg/TFMessage", LATCHED_QOS),
        "/tf": ("tf2_msgs/msg/TFMessage", DEFAULT_QOS),
        "/ouster/points": ("sensor_msgs/msg/PointCloud2", DEFAULT_QOS),
    }
    for name, _, _ in CAMERAS.values():
        topics[f"/{name}/image_raw/compressed"] = ("sensor_msgs/msg/CompressedImage", DEFAULT_QOS)
        topics[f"/{name}/camera_info"] = ("sensor_msgs/msg/CameraInfo", DEFAULT_QOS)
    if keep_gt:
        topics["/ground_truth/pose"] = ("geometry_msgs/msg/PoseStamped", DEFAULT_QOS)
        for name, _, _ in CAMERAS.values():
            topics[f"/ground_truth/{name}/labels"] = ("sensor_msgs/msg/Image", DEFAULT_QOS)
    return topics


def write_bag(sim_dir: Path, out_dir: Path, args) -> dict[str, int]:
    with Reader(sim_dir) as reader:
        start, lidar_from_optical, scans = survey(reader)
        statics = [(start, "/tf_static", m) for m in static_messages(start, lidar_from_optical)]
        tfs = [(s, "/tf", tf_message([transform_stamped(s, "odom", "base_link", tf)]))
               for s, tf in odometry(scans)]
        storage = StoragePlugin.SQLITE3 if args.storage == "sqlite3" else StoragePlugin.MCAP
        topics = output_topics(args.keep_ground_truth)
        counts = dict.fromkeys(topics, 0)
        with Writer(out_dir, version=args.rosbag2_version, storage_plugin=storage) as writer:
            conns = {
                topic: writer.add_connection(topic, msgtype, typestore=TS, offered_qos_profiles=qos)
                for topic, (msgtype, qos) in topics.items()
            }
            # Made-up tf messages sort before the sim's at the same log time (ranks 0 and 1):
            # a consumer then has the transform when the scan it belongs to arrives.
            made = ((t, 0, i, topic, m) for i, (t, topic, m) in enumerate(statics + tfs))
            sim = ((t, 1, i, topic, m) for i, (t, topic, m) in enumerate(convert(reader, args)))
            for logtime, _, _, topic, msg in heapq.merge(made, sim, key=lambda r: r[:3]):
                writer.write(conns[topic], logtime, TS.serialize_cdr(msg, topics[topic][0]))
                counts[topic] += 1
    return counts


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("sim_bag_dir", type=Path, help="a drive-N folder written by `planloc sim`")
    p.add_argument("out_bag_dir", type=Path, help="the bag folder to create (must not exist)")
    p.add_argument("--storage", choices=["sqlite3", "mcap"], default="sqlite3",
                   help="rosbag2 storage plugin (default sqlite3, a .db3 file)")
    p.add_argument("--image-format", choices=["jpeg", "png"], default="jpeg",
                   help="how the camera images are compressed (default jpeg, as most robots send)")
    p.add_argument("--jpeg-quality", type=int, default=95,
                   help="Pillow JPEG quality, 1-95 (default 95)")
    p.add_argument("--rosbag2-version", type=int, choices=[8, 9], default=8,
                   help="metadata version: 8 stores QoS as rosbag2 Humble/Iron do (numbers in a "
                   "YAML string), 9 as Jazzy does (names) (default 8)")
    p.add_argument("--keep-ground-truth", action="store_true",
                   help="keep /ground_truth/pose and the label images (renamed per camera)")
    args = p.parse_args(argv)
    if not 1 <= args.jpeg_quality <= 95:
        p.error("--jpeg-quality must be 1..95")
    return args


def fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def main(argv=None) -> int:
    args = parse_args(argv)
    if not (args.sim_bag_dir / "metadata.yaml").is_file():
        return fail(f"{args.sim_bag_dir} is not a rosbag2 folder (no metadata.yaml)")
    if args.out_bag_dir.exists():
        return fail(f"{args.out_bag_dir} exists already (rosbags' Writer makes it)")
    try:
        counts = write_bag(args.sim_bag_dir, args.out_bag_dir, args)
    except UsageError as err:
        shutil.rmtree(args.out_bag_dir, ignore_errors=True)  # ours: it did not exist before
        return fail(f"{args.sim_bag_dir}: {err}")
    summary = ", ".join(f"{topic} {n}" for topic, n in counts.items())
    print(f"wrote {args.out_bag_dir} ({args.storage}, rosbag2 v{args.rosbag2_version}): "
          f"{sum(counts.values())} messages: {summary}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
