#!/usr/bin/env bash
# Localisation over a long mission (issue 14): one office drive of SCANS scans (default 9,000:
# 30 minutes at 5 Hz) at small image size, localised from no initial pose with oracle
# segmentation and, if a weight file is given, with that network. Prints each run's summary
# (tail of the error, flagged and unnoticed losses, searches, per-scan time) and its memory at
# the start and the end; the JSON reports stay in OUT.
#
#   ops/bench/long_drive.sh [SCANS] [MODEL.plnw] [OUT]
set -euo pipefail
cd "$(dirname "$0")/../.."
scans="${1:-9000}"
model="${2:-}"
out="${3:-target/long-drive}"
planloc="${CARGO_TARGET_DIR:-target}/release/planloc"
cargo build --release -p planloc-ops --quiet
mkdir -p "$out"
if [ ! -f "$out/office/world.json" ]; then
    /usr/bin/time -f "sim: %e s, %M KiB peak" "$planloc" sim --realism easy --style office --seed 7 --trajectories 1 \
        --frames "$scans" --image-size 96x128 --lidar 16x512 --out "$out/office"
fi
segmentations=(gt)
[ -n "$model" ] && segmentations+=("model:$model")
for segmentation in "${segmentations[@]}"; do
    name="${segmentation%%:*}"
    /usr/bin/time -f "$name: %e s wall, %U s user, %M KiB peak" "$planloc" localise \
        --floorplan "$out/office/floorplan.ply" --bag "$out/office/drive-0" \
        --segmentation "$segmentation" --json "$out/$name.json" --poses "$out/$name.csv" 2>&1 | tail -2
    python3 - "$out/$name.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
e = r["xy_error_mm"]
print(f"  {r['frames']} scans: x-y mean {e['mean']:.1f} / median {e['median']:.1f} / p95 {e['p95']:.1f} / max {e['max']:.1f} mm, "
      f"{100 * r['share_over_100mm']:.2f} % over 100 mm; yaw p95 {r['yaw_error_deg']['p95']:.2f} deg; "
      f"flagged losses {r['losses_flagged']}, unnoticed {r['unnoticed_losses']}; searches {len(r['relocalisations'])}; "
      f"localisation median {r['icp_ms']['median']:.1f} / p95 {r['icp_ms']['p95']:.1f} ms; "
      f"memory {r['rss_mb_start']:.0f} MiB at the start, {r['rss_mb_end']:.0f} MiB at the end "
      f"(heap {r['rss_anon_mb_start']:.0f} -> {r['rss_anon_mb_end']:.0f} MiB; the rest is the memory-mapped bag)")
PY
done
