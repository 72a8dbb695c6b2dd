#!/usr/bin/env bash
# The live edge loop at 5 Hz (issue 17): a robot running ROS 2 with rmw_zenoh, played by
# tests/python/ros2_zenoh_peer.py (eclipse-zenoh as the robot's router, rosbags' CDR, dropping
# under congestion as rmw_zenoh does for keep-last topics), and `planloc edge --live` joined to
# it. Measures the latency from a scan's publication to its /planloc/pose (p50, p95, max; both
# ends on this machine's clock), and counts the scans that got no pose. Two sizes: the demo's
# (96x128 images, 16x512 LiDAR) and a real robot's (480x640 images, 16x1024 LiDAR), three cameras
# each; without a network, and with MODEL.plnw if given. The robot starts from its true first
# pose (as an operator gives it), so the numbers are the steady loop, not the first search.
#
#   ops/bench/live_latency.sh [SCANS] [MODEL.plnw] [OUT]
set -euo pipefail
cd "$(dirname "$0")/../.."
scans="${1:-150}"
model="${2:-}"
out="${3:-target/live-latency}"
planloc="${CARGO_TARGET_DIR:-target}/release/planloc"
peer="tests/python/ros2_zenoh_peer.py"
cargo build --release --workspace --quiet
mkdir -p "$out"
out=$(realpath "$out")
port=$((17000 + RANDOM % 2000))
for size in demo:96x128:512 full:480x640:1024; do
    IFS=: read -r name image steps <<<"$size"
    if [ ! -f "$out/$name/world.json" ]; then
        /usr/bin/time -f "sim $name: %e s" "$planloc" sim --realism easy --style office --seed 5 --trajectories 1 \
            --frames "$scans" --image-size "$image" --lidar "16x$steps" --out "$out/$name" >/dev/null
    fi
    # The first ground-truth pose as x, y, z, yaw in degrees.
    start=$(python3 - "$out/$name/drive-0" <<'PY'
import math, sys
from rosbags.highlevel import AnyReader
from pathlib import Path
with AnyReader([Path(sys.argv[1])]) as reader:
    connection = [c for c in reader.connections if c.topic == "/ground_truth/pose"][0]
    _, _, raw = next(reader.messages(connections=[connection]))
    p = reader.deserialize(raw, connection.msgtype).pose
    q = p.orientation
    yaw = math.degrees(math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z)))
    print(f"{p.position.x}, {p.position.y}, {p.position.z}, {yaw}")
PY
)
    runs=(none)
    [ -n "$model" ] && runs+=(model)
    for run in "${runs[@]}"; do
        dir="$out/$name-$run"
        rm -rf "$dir" && mkdir -p "$dir"
        {
            printf '[robot]\nid = "bench"\ndata_dir = "%s/data"\nfloorplan = "%s/%s/floorplan.ply"\n' \
                "$dir" "$out" "$name"
            printf '[tracking]\ninitial_pose = [%s]\n' "$start"
            printf '[ros2]\nconnect = ["tcp/127.0.0.1:%s"]\nidle_timeout_s = 5.0\n' "$port"
            if [ "$run" = model ]; then
                printf '[segmentation]\ninitial_model = "%s"\n' "$(realpath "$model")"
            fi
        } >"$dir/robot.toml"
        python3 "$peer" --bag "$out/$name/drive-0" --listen "tcp/127.0.0.1:$port" \
            --wait-subscriber /lidar/points --linger 10 --out "$dir/peer.jsonl" 2>"$dir/peer.log" &
        peer_pid=$!
        sleep 2
        /usr/bin/time -f "  planloc: %e s wall, %U s user, %M KiB peak" "$planloc" edge --config "$dir/robot.toml" \
            --live --flush-secs 0 --report "$dir/report.json" 2>"$dir/planloc.log" || tail -5 "$dir/planloc.log"
        wait "$peer_pid" || true
        python3 - "$dir" "$name" "$run" <<'PY'
import json, sys
d, name, run = sys.argv[1:4]
lines = [json.loads(l) for l in open(f"{d}/peer.jsonl") if l.strip()]
sent = {l["stamp_ns"]: l["wall_ns"] for l in lines if l["kind"] == "scan_published"}
poses = [l for l in lines if l["kind"] == "pose" and l["stamp_ns"] in sent]
ms = sorted((p["recv_wall_ns"] - sent[p["stamp_ns"]]) / 1e6 for p in poses)
pick = lambda q: ms[min(len(ms) - 1, int(q * len(ms)))]
mission = json.load(open(f"{d}/report.json"))["missions"][0]
e = mission["tracking"]["xy_error_mm"]
print(f"{name} ({run}): {len(sent)} scans published, {len(poses)} poses ({len(sent) - len(poses)} scans without one); "
      f"scan -> /planloc/pose p50 {pick(0.5):.1f} / p95 {pick(0.95):.1f} / max {ms[-1]:.1f} ms; "
      f"x-y error p95 {e['p95']:.1f} mm, unnoticed losses {mission['tracking']['unnoticed_losses']}")
PY
    done
done
