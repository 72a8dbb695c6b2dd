#!/usr/bin/env python3
"""Regenerates bag/testdata/rosbags_written/: a bag written by Python `rosbags` (metadata
version 9, uncompressed MCAP chunks, its own ros2msg schema layout), which the unit test
`reads_a_bag_written_by_rosbags` opens. Run from the repository root with the packages of
tests/python/requirements.txt installed: python3 bag/testdata/make_rosbags_fixture.py"""

import shutil
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

OUT = Path(__file__).parent / "rosbags_written"

ts = get_typestore(Stores.ROS2_HUMBLE)
PointCloud2 = ts.types["sensor_msgs/msg/PointCloud2"]
PointField = ts.types["sensor_msgs/msg/PointField"]
Header = ts.types["std_msgs/msg/Header"]
Time = ts.types["builtin_interfaces/msg/Time"]
Image = ts.types["sensor_msgs/msg/Image"]

shutil.rmtree(OUT, ignore_errors=True)
with Writer(OUT, version=9, storage_plugin=StoragePlugin.MCAP) as w:
    points = w.add_connection("/points", PointCloud2.__msgtype__, typestore=ts)
    image = w.add_connection("/image", Image.__msgtype__, typestore=ts)
    # Fields in the order intensity, z, x, y with 4 bytes of padding: point_step 20.
    layout = [("intensity", "<f4"), ("z", "<f4"), ("pad", "<f4"), ("x", "<f4"), ("y", "<f4")]
    pts = np.zeros(3, dtype=layout)
    pts["x"] = [1, 2, np.nan]
    pts["y"] = [3, 4, 5]
    pts["z"] = [5, 6, 7]
    pts["intensity"] = 9
    fields = [
        PointField("intensity", 0, 7, 1),
        PointField("z", 4, 7, 1),
        PointField("x", 12, 7, 1),
        PointField("y", 16, 7, 1),
    ]
    data = np.frombuffer(pts.tobytes(), dtype=np.uint8)
    cloud = PointCloud2(Header(Time(1, 2), "lidar"), 1, 3, fields, False, 20, 60, data, False)
    w.write(points, 1000, ts.serialize_cdr(cloud, PointCloud2.__msgtype__))
    # bgr8, 2x2, step 8 (2 bytes of row padding).
    img = Image(Header(Time(1, 3), "cam"), 2, 2, "bgr8", 0, 8, np.arange(16, dtype=np.uint8))
    w.write(image, 500, ts.serialize_cdr(img, Image.__msgtype__))
