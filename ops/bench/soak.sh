#!/usr/bin/env bash
# Soak (issue 15): ROBOTS robot processes drive an office again and again at the fastest pace
# for MINUTES, through one `planloc router`, against one `planloc cloud` that trains rounds as
# frames arrive. Everything on loopback, plain TCP (the TLS and access-rule paths are tested in
# ops/tests/fleet_netns.rs). Prints, per robot, frames produced against frames the cloud holds,
# p50/p95 frame-to-ack and announce-to-swap times, the version it ran at the end; the memory
# (VmRSS) of every process a minute in and at the end; and the rounds trained.
#
#   ops/bench/soak.sh [ROBOTS] [MINUTES] [OUT]
set -euo pipefail
cd "$(dirname "$0")/../.."
robots="${1:-8}"
minutes="${2:-30}"
out="${3:-target/soak}"
planloc="$(realpath "${CARGO_TARGET_DIR:-target}")/release/planloc"
cargo build --release -p planloc-ops --quiet
rm -rf "$out" && mkdir -p "$out" && cd "$out"
port=$((20000 + RANDOM % 20000))

"$planloc" sim --realism easy --style office --seed 5 --trajectories "$robots" --frames 300 --image-size 48x64 \
    --lidar 16x512 --out office 2>&1 | tail -1
fleet="[fleet]
name = \"soak\"
[fleet.zenoh]
mode = \"client\"
connect = [\"tcp/127.0.0.1:$port\"]"
printf '[fleet]\nname = "soak"\n[fleet.zenoh]\nmode = "router"\nlisten = ["tcp/127.0.0.1:%s"]\n' "$port" > router.toml
printf '%s\n[cloud]\ndata_dir = "cloud"\nsigning_key = "cloud/signing.key"\n[rounds]\nmin_new_frames = 300\n[training]\ninput_height = 64\ninput_width = 64\nmax_epochs = 1\nbatch_size = 4\n' "$fleet" > cloud.toml

pids=()
cleanup() { kill "${pids[@]}" 2>/dev/null || true; }
trap cleanup EXIT
NO_COLOR=1 "$planloc" router --config router.toml > router.log 2>&1 & router=$!; pids+=("$router")
sleep 1
NO_COLOR=1 "$planloc" cloud --config cloud.toml > cloud.log 2>&1 & cloud=$!; pids+=("$cloud")
for _ in $(seq 100); do [ -f cloud/signing.key.pub ] && grep -q "cloud running" cloud.log && break; sleep 0.2; done
robot_pids=()
for i in $(seq "$robots"); do
    printf '%s\n[robot]\nid = "robot-%s"\ndata_dir = "robot-%s"\nfloorplan = "office/floorplan.ply"\ncloud_public_key = "cloud/signing.key.pub"\n[segmentation]\ninput_height = 64\ninput_width = 64\n[pseudolabel]\nevery_nth_frame = 4\n[outbox]\nresend_after_secs = 1.0\n' \
        "$fleet" "$i" "$i" > "robot-$i.toml"
    NO_COLOR=1 "$planloc" edge --config "robot-$i.toml" --bag "office/drive-$((i - 1))" --pace fastest \
        --until-secs $((minutes * 60)) --flush-secs 120 --report "robot-$i.json" > "robot-$i.log" 2>&1 &
    robot_pids+=($!); pids+=($!)
done

rss() { for pid in "$@"; do awk '/VmRSS/ {printf "%d ", $2 / 1024}' "/proc/$pid/status" 2>/dev/null || printf -- "- "; done; }
sleep 60
echo "rss_start_mib router $(rss "$router") cloud $(rss "$cloud") robots $(rss "${robot_pids[@]}")" | tee rss.txt
sleep $((minutes * 60 - 70))
echo "rss_end_mib router $(rss "$router") cloud $(rss "$cloud") robots $(rss "${robot_pids[@]}")" | tee -a rss.txt
for pid in "${robot_pids[@]}"; do wait "$pid" || echo "a robot exited with $?"; done
kill -TERM "$cloud"; wait "$cloud" || true
kill -TERM "$router"; wait "$router" || true
"$planloc" cloud stats --config cloud.toml > stats.json

python3 - "$robots" "$minutes" <<'PY'
import json, sys
robots, minutes = int(sys.argv[1]), int(sys.argv[2])
stats = json.load(open("stats.json"))
held = {(r["robot"], r["incarnation"]): r for r in stats["robots"]}
produced = delivered = 0
print(f"{robots} robots, {minutes} min, fastest pace, one router, one cloud")
print("robot | scans | frames produced | frames the cloud holds | frame-to-ack p50 / p95 ms | swaps | announce-to-swap p50 / p95 s | version at the end")
for i in range(1, robots + 1):
    r = json.load(open(f"robot-{i}.json"))
    o = r["outbox"]
    made = o["next_seq"] - 1
    have = held.get((r["robot"], o["incarnation"]), {"frames": 0})["frames"]
    produced += made
    delivered += have
    ack = r["frame_to_ack_ms"] or {"p50": float("nan"), "p95": float("nan")}
    swap = r["announce_to_swap_secs"] or {"p50": float("nan"), "p95": float("nan")}
    scans = sum(m["scans"] for m in r["missions"])
    print(f"{r['robot']} | {scans} | {made} | {have} | {ack['p50']:.0f} / {ack['p95']:.0f} | {r['swaps']} | "
          f"{swap['p50']:.1f} / {swap['p95']:.1f} | {r['model_version']}")
versions = stats["versions"]
print(f"frames: {delivered} held of {produced} produced; {len(versions)} versions (rounds) trained, newest {versions[-1]['version'] if versions else None}")
print(open("rss.txt").read().strip())
PY
