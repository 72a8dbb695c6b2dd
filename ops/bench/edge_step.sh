#!/usr/bin/env bash
# The robot's whole step at full size (issue 19): an office drive of SCANS scans (default 150:
# 30 s at 5 Hz) with a 16x1024 LiDAR and three 480x640 cameras, run by `planloc edge --pace
# realtime` from its true first pose, the network at each input size of SIZES (default 480x640
# 384x512 288x384 192x256), pseudolabels every third scan. In real time a scan that comes
# while the robot is still busy replaces the one waiting, so each run gives the latency
# from a scan's arrival to its pose (median / p95 / max), its parts (segmentation, ICP and any
# search, labels on their own thread), the scans dropped and the cores busy. Reports stay in OUT.
#
#   [SIZES="480x640 288x384"] [PACE=fastest] [REALISM=paper] \
#       ops/bench/edge_step.sh MODEL.plnw [SCANS] [OUT]
#
# The world is `easy` unless REALISM says otherwise, so that the drive is tracked throughout
# and the figure is the tracked step: a robot lost in a paper-realism office searches for
# seconds a scan (issue 14). Where the bag has ground truth each run also gives the network's
# mIoU inside the LiDAR's field of view on the pseudolabelled scans; those differ from run to
# run wherever tracking does (ops/bench/input_size.sh scores sizes on the same images).
#
# MODEL is any planloc weight file: its input size is overridden (segmentation.input_height /
# input_width), and a network's time does not depend on what it learnt.
set -euo pipefail
cd "$(dirname "$0")/../.."
model="$(realpath "${1:?usage: ops/bench/edge_step.sh MODEL.plnw [SCANS] [OUT]}")"
scans="${2:-150}"
out="${3:-target/edge-step}"
sizes="${SIZES:-480x640 384x512 288x384 192x256}"
pace="${PACE:-realtime}"
realism="${REALISM:-easy}"
planloc="${CARGO_TARGET_DIR:-target}/release/planloc"
cargo build --release -p planloc-ops --quiet
# The figures depend on the host as much as on the code: say which one ran them.
echo "host: $(nproc) cores, $(lscpu 2>/dev/null | sed -n 's/^Model name: *//p' | head -1), family $(lscpu 2>/dev/null | sed -n 's/^CPU family: *//p' | head -1)"
mkdir -p "$out"
out="$(realpath "$out")"
if [ ! -f "$out/office/world.json" ]; then
    /usr/bin/time -f "sim: %e s" "$planloc" sim --realism "$realism" --style office --seed 1 --trajectories 1 \
        --frames "$scans" --image-size 480x640 --lidar 16x1024 --out "$out/office"
fi
initial_pose="$(python3 - "$out/office/world.json" <<'PY'
import json, math, sys
p = json.load(open(sys.argv[1]))["trajectories"][0]["initial_pose"]
(x, y, z), (qx, qy, qz, qw) = p["translation_m"], p["rotation_xyzw"]
yaw = math.degrees(math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy ** 2 + qz ** 2)))
print(f"[{x}, {y}, {z}, {yaw}]")
PY
)"
for size in $sizes; do
    height="${size%x*}"
    width="${size#*x}"
    rm -rf "$out/robot-$size"
    name="$(basename "$model" .plnw)-$size-$pace"
    cat > "$out/robot-$size.toml" <<TOML
[fleet]
name = "edge-step-bench"
[fleet.zenoh]
mode = "peer"
listen = ["tcp/127.0.0.1:0"]
connect = []
[robot]
id = "bench-robot"
data_dir = "$out/robot-$size"
floorplan = "$out/office/floorplan.ply"
[segmentation]
input_height = $height
input_width = $width
initial_model = "$model"
[tracking]
initial_pose = $initial_pose
TOML
    "$planloc" edge --config "$out/robot-$size.toml" --bag "$out/office/drive-0" --pace "$pace" \
        --flush-secs 0 --report "$out/report-$name.json" 2>&1 | grep -E "ms a scan|WARN|ERROR" || true
    python3 - "$out/report-$name.json" "$name" <<'PY'
import json, sys
m = json.load(open(sys.argv[1]))["missions"][0]
s = m["step"]
def f(k):
    v = s.get(k)
    return "-" if v is None else f"{v['median']:.0f} / {v['p95']:.0f} / {v['max']:.0f}"
e = m["tracking"]["xy_error_mm"]
print(f"{sys.argv[2]}: {m['scans']} scans localised, {m['scans_dropped']} dropped, {m['scans_not_labelled']} not labelled; "
      f"latency {f('latency_ms')} ms (median / p95 / max); segment {f('segment_ms')}, localise {f('localise_ms')}, "
      f"label {f('label_ms')}; {m['cpu_cores_busy']:.2f} cores busy; x-y p95 {e['p95']:.1f} mm, "
      f"unnoticed {m['tracking']['unnoticed_losses']}; network mIoU in the field of view {m['miou_fov']}")
PY
done
