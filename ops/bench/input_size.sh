#!/usr/bin/env bash
# The network's input size by measurement (issue 19): mIoU and time at each size of SIZES
# (default 480x640 384x512 288x384 192x256). One network is trained per size on the ground truth of
# the same paper-realism office drive (seed 2, FRAMES scans, three 480x640 cameras, EPOCHS
# epochs at LR, as the demo's pretraining), then each runs on another office (seed 1, ops/bench/edge_step.sh's drive) at its
# own size, and the 480x640 network also at the smaller sizes (what
# segmentation.input_height / input_width do to a trained model). Every run is `planloc edge
# --pace fastest` (no scan dropped, so all are scored on the same scans); the mIoU is inside
# the LiDAR's field of view at the images' size, on the pseudolabelled scans.
#
#   ops/bench/input_size.sh [OUT]      (FRAMES=100 EPOCHS=4 LR=1e-3 by default; about 25 minutes on 2 cores)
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
if [ ! -f "$out/train-office/world.json" ]; then
    "$planloc" sim --realism paper --style office --seed 2 --trajectories 1 --frames "$frames" \
        --image-size 480x640 --lidar 16x512 --out "$out/train-office"
fi
for size in $sizes; do
    if [ ! -f "$out/net-$size.plnw" ]; then
        /usr/bin/time -f "train $size: %e s" "$planloc" train --data "$out/train-office/drive-0" --size "$size" \
            --epochs "$epochs" --lr "$lr" --seed 1 --out "$out/net-$size.plnw" --json "$out/train-$size.json" 2>&1 | tail -1
    fi
done
first="${sizes%% *}"
for size in $sizes; do
    SIZES="$size" PACE=fastest REALISM=paper ops/bench/edge_step.sh "$out/net-$size.plnw" 150 "$out/edge" | grep -v "^sim"
    if [ "$size" != "$first" ]; then
        SIZES="$size" PACE=fastest REALISM=paper ops/bench/edge_step.sh "$out/net-$first.plnw" 150 "$out/edge" | grep -v "^sim"
    fi
done
