"""A foreign peer: Python's rosbags computes the RIHS01 type hashes of ROS 2 Jazzy messages
(what rmw_zenoh puts in each topic's key). Prints one JSON object {type: hash}.

usage: type_hashes.py TYPE...
"""

import json
import sys

from rosbags.typesys import Stores, get_typestore

store = get_typestore(Stores.ROS2_JAZZY)
print(json.dumps({name: store.hash_rihs01(name) for name in sys.argv[1:]}))
