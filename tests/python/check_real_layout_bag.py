#!/usr/bin/env python3
"""Checks a bag written by tests/python/real_layout_bag.py against the `planloc sim` bag it was
made from, reading both with Python `rosbags` (ROS 2 Humble typestore): topics, types, counts,
write order, /tf_static's QoS, that the points are the sim's values, that the JPEGs decode to the
sim's images, that the camera models and the tf tree give the sim's answers.

Usage: python3 tests/python/check_real_layout_bag.py OUT_BAG_DIR SIM_BAG_DIR
Prints one line a check ("ok ..." or "FAIL ..."); exits 1 if any failed, 2 for a missing bag.
The transforms are checked with 4x4 matrices, not the converter's quaternion code, so a mistake
there is not repeated here.
"""

import argparse
import io
import sqlite3
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from PIL import Image as PilImage
from rosbags.interfaces import QosDurability, QosReliability
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_HUMBLE)
CAMERAS = {  # sim camera -> real name, link frame, optical frame
    "cam0": ("camera/color", "camera_link", "camera_color_optical_frame"),
    "cam1": ("left/color", "left_link", "left_color_optical_frame"),
    "cam2": ("right/color", "right_link", "right_color_optical_frame"),
}
OUSTER_FIELDS = [("x", 0, 8, 1), ("y", 8, 8, 1), ("z", 16, 8, 1), ("intensity", 24, 7, 1),
                 ("t", 28, 6, 1), ("reflectivity", 32, 4, 1)]
# Mean absolute difference per channel a JPEG may have from the sim's image (0-255 scale): met
# by --jpeg-quality 30 and more; a swapped R and B or a shifted row would be far above it.
JPEG_TOLERANCE = 12.0


class Checks:
    def __init__(self):
        self.failed = 0

    def __call__(self, ok: bool, what: str, detail: str = ""):
        if not ok:
            self.failed += 1
        tail = f": {detail}" if detail else ""
        print(f"{'ok  ' if ok else 'FAIL'} {what}{tail}")
        return ok


def load(bag_dir: Path):
    """topic -> [(log time, message, raw)], topic -> connection, the bag's start."""
    msgs, conns = defaultdict(list), {}
    with Reader(bag_dir) as reader:
        for conn in reader.connections:
            conns[conn.topic] = conn
        for conn, logtime, raw in reader.messages():
            msgs[conn.topic].append((logtime, TS.deserialize_cdr(raw, conn.msgtype), bytes(raw)))
        return msgs, conns, reader.start_time


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def raw_storage(bag_dir: Path):
    """The storage file as written: its log times in file order, the raw QoS string per topic."""
    files = sorted(p for p in bag_dir.iterdir() if p.suffix in (".db3", ".mcap"))
    order, qos = [], {}
    for path in files:
        if path.suffix == ".db3":
            with sqlite3.connect(f"file:{path}?mode=ro", uri=True) as db:
                order += [t for (t,) in db.execute("SELECT timestamp FROM messages ORDER BY id")]
                qos.update(db.execute("SELECT name, offered_qos_profiles FROM topics").fetchall())
        else:
            with path.open("rb") as f:
                reader = make_reader(f)
                for _, channel, message in reader.iter_messages(log_time_order=False):
                    order.append(message.log_time)
                for channel in reader.get_summary().channels.values():
                    qos[channel.topic] = channel.metadata.get("offered_qos_profiles", "")
    return files, order, qos


# --- Transforms as 4x4 matrices -------------------------------------------------------------


def matrix(q, t):
    x, y, z, w = q / np.linalg.norm(q)
    m = np.eye(4)
    m[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    m[:3, 3] = t
    return m


def tf_matrix(tf):
    r, t = tf.transform.rotation, tf.transform.translation
    return matrix(np.array([r.x, r.y, r.z, r.w]), [t.x, t.y, t.z])


def pose_matrix(pose):
    o, p = pose.orientation, pose.position
    return matrix(np.array([o.x, o.y, o.z, o.w]), [p.x, p.y, p.z])


def worst(a, b) -> float:
    return float(np.max(np.abs(a - b)))


# --- The checks -----------------------------------------------------------------------------


def expected_topics(keep_gt: bool):
    topics = {"/tf_static": "tf2_msgs/msg/TFMessage", "/tf": "tf2_msgs/msg/TFMessage",
              "/ouster/points": "sensor_msgs/msg/PointCloud2"}
    for name, _, _ in CAMERAS.values():
        topics[f"/{name}/image_raw/compressed"] = "sensor_msgs/msg/CompressedImage"
        topics[f"/{name}/camera_info"] = "sensor_msgs/msg/CameraInfo"
    if keep_gt:
        topics["/ground_truth/pose"] = "geometry_msgs/msg/PoseStamped"
        for name, _, _ in CAMERAS.values():
            topics[f"/ground_truth/{name}/labels"] = "sensor_msgs/msg/Image"
    return topics


def check_layout(check, out_dir, out, conns, sim):
    files, order, raw_qos = raw_storage(out_dir)
    meta = (out_dir / "metadata.yaml").read_text()
    ident = next((ln.split(":", 1)[1].strip() for ln in meta.splitlines()
                  if ln.strip().startswith("storage_identifier:")), "?")
    version = next((ln.split(":", 1)[1].strip() for ln in meta.splitlines()
                    if ln.strip().startswith("version:")), "?")
    check(len(files) == 1 and ident == files[0].suffix.lstrip(".").replace("db3", "sqlite3"),
          "storage", f"metadata version {version}, storage_identifier {ident}, "
          f"files {[p.name for p in files]}")
    keep_gt = "/ground_truth/pose" in conns
    want = expected_topics(keep_gt)
    got = {topic: conn.msgtype for topic, conn in conns.items()}
    check(got == want, f"topics and types ({'with' if keep_gt else 'without'} ground truth)",
          f"{len(got)} topics" if got == want else f"got {sorted(got.items())}")
    check(order == sorted(order) and len(order) == sum(map(len, out.values())),
          "messages stored in log-time order", f"{len(order)} messages")

    counts = {topic: len(out[topic]) for topic in want}
    n_scans = len(sim["/lidar/points"])
    expect = {"/tf_static": 4, "/tf": 2 * n_scans - 1 if n_scans else 0, "/ouster/points": n_scans}
    for cam, (name, _, _) in CAMERAS.items():
        expect[f"/{name}/image_raw/compressed"] = len(sim[f"/{cam}/image_raw"])
        expect[f"/{name}/camera_info"] = len(sim[f"/{cam}/camera_info"])
        if keep_gt:
            expect[f"/ground_truth/{name}/labels"] = len(sim[f"/ground_truth/{cam}/labels"])
    if keep_gt:
        expect["/ground_truth/pose"] = len(sim["/ground_truth/pose"])
    check(counts == expect, "message counts", ", ".join(f"{t} {n}" for t, n in counts.items())
          if counts == expect else f"got {counts}, expected {expect}")

    qos = conns["/tf_static"].ext.offered_qos_profiles
    check(len(qos) == 1 and qos[0].durability == QosDurability.TRANSIENT_LOCAL
          and qos[0].reliability == QosReliability.RELIABLE,
          "/tf_static offered QoS transient_local + reliable", repr(raw_qos.get("/tf_static")))
    latched = [t for t, c in conns.items() if t != "/tf_static" and any(
        q.durability == QosDurability.TRANSIENT_LOCAL for q in c.ext.offered_qos_profiles)]
    check(not latched, "no other topic transient_local", ", ".join(latched))


def same_times(out_list, sim_list) -> bool:
    """Same log times and header stamps, message for message."""
    return [(t, stamp_ns(m)) for t, m, _ in out_list] == [(t, stamp_ns(m)) for t, m, _ in sim_list]


def check_points(check, out, sim):
    outs, sims = out["/ouster/points"], sim["/lidar/points"]
    check(same_times(outs, sims), "/ouster/points log times and stamps are the sim's")
    bad_layout, bad_values, n_points = [], [], 0
    for i, ((_, o, _), (_, s, _)) in enumerate(zip(outs, sims)):
        n = s.width * s.height
        n_points += n
        fields = [(f.name, f.offset, f.datatype, f.count) for f in o.fields]
        if (fields != OUSTER_FIELDS or o.header.frame_id != "os_lidar" or o.point_step != 36
                or o.height != 1 or o.width != n or o.row_step != 36 * n or o.is_dense
                or o.is_bigendian or len(o.data) != 36 * n):
            bad_layout.append(i)
            continue
        rows = np.frombuffer(o.data.tobytes(), dtype=np.uint8).reshape(n, 36)
        srows = np.frombuffer(s.data.tobytes(), dtype=np.uint8).reshape(n, s.point_step)
        soff = {f.name: f.offset for f in s.fields}
        for name, off, dtype in [("x", 0, "<f8"), ("y", 8, "<f8"), ("z", 16, "<f8"),
                                 ("intensity", 24, "<f4")]:
            size = np.dtype(dtype).itemsize
            got = rows[:, off:off + size].copy().view(dtype)[:, 0]
            want = srows[:, soff[name]:soff[name] + 4].copy().view("<f4")[:, 0].astype(dtype)
            # Bit for bit (NaN payloads too), not merely close.
            if not np.array_equal(got.view(f"<u{size}"), want.view(f"<u{size}")):
                bad_values.append((i, name))
        if rows[:, 28:36].any():
            bad_values.append((i, "t/reflectivity/padding not 0"))
    check(not bad_layout, "/ouster/points layout: os_lidar, xyz float64, intensity, t, "
          "reflectivity, step 36, no ring", f"bad messages {bad_layout}" if bad_layout else "")
    check(not bad_values, "/ouster/points values are the sim's, bit for bit",
          f"{bad_values[:5]}" if bad_values else f"{n_points} points in {len(outs)} scans")


def check_cameras(check, out, sim):
    for cam, (name, _, frame) in CAMERAS.items():
        outs, sims = out[f"/{name}/image_raw/compressed"], sim[f"/{cam}/image_raw"]
        check(same_times(outs, sims), f"/{name}/image_raw/compressed log times and stamps")
        problems, diffs = [], []
        for i, ((_, o, _), (_, s, _)) in enumerate(zip(outs, sims)):
            img = PilImage.open(io.BytesIO(o.data.tobytes()))
            img.load()
            # JPEG as most robots send, or lossless PNG (--image-format png).
            expected = {"JPEG": "rgb8; jpeg compressed bgr8", "PNG": "rgb8; png compressed bgr8"}
            if (img.format not in expected or img.mode != "RGB" or img.size != (s.width, s.height)
                    or o.format != expected[img.format] or o.header.frame_id != frame):
                problems.append(f"#{i}: {img.format} {img.mode} {img.size} {o.format!r} "
                                f"{o.header.frame_id}")
                continue
            rows = np.frombuffer(s.data.tobytes(), dtype=np.uint8).reshape(s.height, s.step)
            want = rows[:, :s.width * 3].reshape(s.height, s.width, 3).astype(float)
            diffs.append(float(np.abs(np.asarray(img, dtype=float) - want).mean()))
        if diffs and max(diffs) > JPEG_TOLERANCE:
            problems.append(f"mean abs difference {max(diffs):.2f} > {JPEG_TOLERANCE}")
        check(not problems, f"/{name}/image_raw/compressed decodes to the sim's {cam} images",
              "; ".join(problems[:3]) if problems else
              f"{len(outs)} images {sims[0][1].width}x{sims[0][1].height} RGB, "
              f"mean abs difference <= {max(diffs, default=0):.2f}")

        outs, sims = out[f"/{name}/camera_info"], sim[f"/{cam}/camera_info"]
        bad = [i for i, ((_, o, _), (_, s, _)) in enumerate(zip(outs, sims)) if not (
            o.header.frame_id == frame and o.distortion_model == "rational_polynomial"
            and list(o.d) == list(s.d) + [0.0, 0.0, 0.0] and len(s.d) == 5
            and s.distortion_model == "plumb_bob" and o.width == s.width and o.height == s.height
            and np.array_equal(o.k, s.k) and np.array_equal(o.r, s.r)
            and np.array_equal(o.p, s.p))]
        d = [float(x) for x in outs[0][1].d] if outs else []
        check(same_times(outs, sims) and not bad,
              f"/{name}/camera_info: rational_polynomial = the sim's plumb_bob, same K R P",
              f"bad messages {bad}" if bad else f"d = {d}")


def check_tf(check, out, sim, start):
    statics = out["/tf_static"]
    tfs = [tf for _, m, _ in statics for tf in m.transforms]
    stamps = {t for t, _, _ in statics} | {stamp_ns(tf) for tf in tfs}
    check(stamps == {start}, "/tf_static log times and stamps at the bag's start",
          f"{len(statics)} messages, {len(tfs)} transforms, stamp {sorted(stamps)}")
    parent = {tf.child_frame_id: (tf.header.frame_id, tf_matrix(tf)) for tf in tfs}
    check(len(parent) == len(tfs) and parent.get("os_lidar", ("",))[0] == "base_link",
          "/tf_static is a tree rooted at base_link -> os_lidar",
          ", ".join(f"{p} -> {c}" for c, (p, _) in parent.items()))

    def lidar_from(frame):
        m = np.eye(4)
        for _ in range(len(parent)):  # a cycle ends here, not in an endless loop
            if frame == "os_lidar":
                return m
            if frame not in parent:
                return None
            frame, hop = parent[frame]
            m = hop @ m
        return None

    sim_static = {tf.child_frame_id: tf_matrix(tf) for _, m, _ in sim["/tf_static"]
                  for tf in m.transforms if tf.header.frame_id == "lidar"}
    for cam, (_, link, optical) in CAMERAS.items():
        got = lidar_from(optical)
        path_ok = got is not None and parent[optical][0] == link and parent[link][0] == "os_lidar"
        err = worst(got, sim_static[f"{cam}_optical"]) if path_ok else float("inf")
        check(path_ok and err <= 1e-9, f"os_lidar -> {link} -> {optical} = sim lidar -> "
              f"{cam}_optical", f"max difference {err:.1e}")

    # odom -> base_link -> os_lidar at each scan is the sim's map_from_lidar (odom = map).
    base_from_lidar = parent["os_lidar"][1] if "os_lidar" in parent else np.eye(4)
    odom = {stamp_ns(tf): (t, tf) for t, m, _ in out["/tf"] for tf in m.transforms}
    frames_ok = all(tf.header.frame_id == "odom" and tf.child_frame_id == "base_link"
                    and t == s for s, (t, tf) in odom.items())
    scans = [stamp_ns(m) for _, m, _ in sim["/lidar/points"]]
    poses = {stamp_ns(m): pose_matrix(m.pose) for _, m, _ in sim["/ground_truth/pose"]}
    errs = [worst(tf_matrix(odom[s][1]) @ base_from_lidar, poses[s]) if s in odom
            else float("inf") for s in scans]
    between = sorted(set(odom) - set(scans))
    midway_ok = len(between) == max(len(scans) - 1, 0) and all(
        a < b < c for a, b, c in zip(scans, between, scans[1:]))
    check(frames_ok and midway_ok and max(errs, default=0) <= 1e-9,
          "/tf odom -> base_link at every scan (= ground truth) and midway between scans",
          f"{len(odom)} transforms, max difference at scans {max(errs, default=0):.1e}")
    if midway_ok:
        errs = [midway_error(tf_matrix(odom[a][1]), tf_matrix(odom[b][1]), tf_matrix(odom[c][1]),
                             (b - a) / (c - a)) for a, b, c in zip(scans, between, scans[1:])]
        check(max(errs, default=0) <= 1e-9, "/tf midway: position linear, rotation slerp",
              f"max difference {max(errs, default=0):.1e}")


def angle(r) -> float:
    # atan2, not arccos of the trace: that loses half the digits near 0.
    axis = [r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]
    return float(np.arctan2(np.linalg.norm(axis) / 2, (np.trace(r) - 1) / 2))


def midway_error(m0, mf, m1, f) -> float:
    """How far mf is from the interpolation of m0 and m1 at f: a slerp turns about one axis,
    f of the whole angle from m0 and 1 - f of it to m1."""
    lerp = m0[:3, 3] + f * (m1[:3, 3] - m0[:3, 3])
    whole, part, rest = (angle(a[:3, :3].T @ b[:3, :3]) for a, b in ((m0, m1), (m0, mf), (mf, m1)))
    return max(worst(mf[:3, 3], lerp), abs(part - f * whole), abs(rest - (1 - f) * whole))


def check_ground_truth(check, out, conns, sim):
    if "/ground_truth/pose" not in conns:
        left = [t for t in conns if t.startswith("/ground_truth")]
        check(not left, "no /ground_truth topics", ", ".join(left))
        return
    outs, sims = out["/ground_truth/pose"], sim["/ground_truth/pose"]
    same = [r for _, _, r in outs] == [r for _, _, r in sims]
    check(same and same_times(outs, sims),
          "/ground_truth/pose kept byte for byte")
    for cam, (name, _, frame) in CAMERAS.items():
        outs, sims = out[f"/ground_truth/{name}/labels"], sim[f"/ground_truth/{cam}/labels"]
        ok = same_times(outs, sims) and all(
            o.header.frame_id == frame and np.array_equal(o.data, s.data)
            and (o.encoding, o.width, o.height, o.step) == (s.encoding, s.width, s.height, s.step)
            for (_, o, _), (_, s, _) in zip(outs, sims))
        check(ok, f"/ground_truth/{name}/labels = sim's {cam} labels, in frame {frame}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out_bag_dir", type=Path, help="the bag real_layout_bag.py wrote")
    p.add_argument("sim_bag_dir", type=Path, help="the `planloc sim` bag it was made from")
    args = p.parse_args()
    for bag in (args.out_bag_dir, args.sim_bag_dir):
        if not (bag / "metadata.yaml").is_file():
            print(f"error: {bag} is not a rosbag2 folder (no metadata.yaml)", file=sys.stderr)
            return 2
    out, conns, start = load(args.out_bag_dir)
    sim, _, sim_start = load(args.sim_bag_dir)
    check = Checks()
    check(start == sim_start, "bag starts when the sim's does", str(start))
    check_layout(check, args.out_bag_dir, out, conns, sim)
    if check.failed:  # the rest assumes the topics are there
        print(f"{check.failed} checks failed", file=sys.stderr)
        return 1
    check_points(check, out, sim)
    check_cameras(check, out, sim)
    check_tf(check, out, sim, start)
    check_ground_truth(check, out, conns, sim)
    if check.failed:
        print(f"{check.failed} checks failed", file=sys.stderr)
        return 1
    print("all checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
