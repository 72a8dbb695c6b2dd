#!/usr/bin/env bash
# The network's input size by measurement (issue 19): mIoU at each size of SIZES (default
# 480x640 384x512 288x384 192x256). One network is trained per size on the ground truth of one
# paper-realism office drive (seed 2, FRAMES scans, three 480x640 cameras; EPOCHS epochs at LR,
# as the demo's pretraining). Each is scored with `planloc eval` on another paper office (seed
# 1, 150 scans, 450 images) at its own size, and the 480x640 network also at every smaller size
# (what segmentation.input_height / input_width do to a trained model). The mIoU is over the
# whole image at the network's input size. The time of each size on the robot is
# ops/bench/edge_step.sh's (give it OUT/net-480x640.plnw).
#
#   ops/bench/input_size.sh [OUT]      (FRAMES=100 EPOCHS=4 LR=1e-3; about 15 minutes on 2 cores)
set -euo pipefail
cd "$(dirname "$0")/../.."
out="${1:-target/input-size}"
sizes="${SIZES:-480x640 384x512 288x384 192x256}"
frames="${FRAMES:-100}"
epochs="${EPOCHS:-4}"
lr="${LR:-1e-3}"
planloc="${CARGO_TARGET_DIR:-target}/release/planloc"
cargo build --release -p planloc-ops --quiet
mkdir -p "$out"
for world in "train-office 2 $frames" "test-office 1 150"; do
    read -r name seed scans <<< "$world"
    if [ ! -f "$out/$name/world.json" ]; then
        "$planloc" sim --realism paper --style office --seed "$seed" --trajectories 1 --frames "$scans" \
            --image-size 480x640 --lidar 16x512 --out "$out/$name" 2>&1 | tail -1
    fi
done
for size in $sizes; do
    if [ ! -f "$out/net-$size.plnw" ]; then
        /usr/bin/time -f "train $size: %e s" "$planloc" train --data "$out/train-office/drive-0" --size "$size" \
            --epochs "$epochs" --lr "$lr" --seed 1 --out "$out/net-$size.plnw" --json "$out/train-$size.json" 2>&1 | tail -1
    fi
done
first="${sizes%% *}"
score() { # MODEL SIZE NAME
    "$planloc" eval --model "$out/$1.plnw" --size "$2" --data "$out/test-office/drive-0" --json "$out/eval-$3.json" \
        > /dev/null 2>&1
    python3 -c "import json, sys; r = json.load(open(sys.argv[1])); print(f'{sys.argv[2]}: mIoU {r[\"miou_full\"]:.3f}')" \
        "$out/eval-$3.json" "$3"
}
for size in $sizes; do
    score "net-$size" "$size" "net-$size-at-$size"
    [ "$size" != "$first" ] && score "net-$first" "$size" "net-$first-at-$size"
done
for size in $sizes; do
    python3 -c "import json, sys; r = json.load(open(sys.argv[1]))
print(f'{sys.argv[2]}: {r[\"duration_secs\"] / r[\"epochs\"] / r[\"train_frames\"] * 100:.1f} s of training per 100 frames per epoch')" \
        "$out/train-$size.json" "$size"
done
