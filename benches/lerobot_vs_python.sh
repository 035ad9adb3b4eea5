#!/usr/bin/env bash
# Benchmark (not a test): LeRobot datasets in and out, against what a user's own
# script does with lerobot 0.4.4 (benches/lerobot_peer.py), on the same dataset, in
# one run, as ratios:
#   ingest: `raidstore ingest lerobot` vs iterating LeRobotDataset over every frame
#           (pyav video backend) into numpy arrays;
#   export: `raidstore export lerobot` of the ingested episodes vs lerobot's own
#           writer on the same frames held in memory (create/add_frame/save_episode).
# Usage: benches/lerobot_vs_python.sh [EPISODES] [FRAMES] [SIZE] [MODE]
#        (default 20 episodes x 100 frames, two 128 px cameras, video)
set -euo pipefail
cd "$(dirname "$0")/.."
EPISODES=${1:-20}
FRAMES=${2:-100}
SIZE=${3:-128}
MODE=${4:-video}
BIN=./target/release/raidstore
PY=.venv-lerobot/bin/python
export HF_HUB_OFFLINE=1
NAME=lerobot_${MODE}_${EPISODES}x${FRAMES}_${SIZE}
DATA=bench-data/$NAME
OUT=benches/results/lerobot_vs_python_${MODE}.txt
cargo build --release -q
mkdir -p bench-data benches/results

# The peer writer makes the dataset both sides read.
WRITE=$($PY benches/lerobot_peer.py write "$DATA" "$EPISODES" "$FRAMES" "$SIZE" "$MODE" 2>/dev/null | tail -1)
MB=$(du -sm "$DATA" | cut -f1)
READ=$($PY benches/lerobot_peer.py read "$DATA" 2>/dev/null | tail -1)

STORE=bench-data/lerobot-store-$NAME
rm -rf "$STORE" "bench-data/$NAME-export"
cat $(find "$DATA" -type f) > /dev/null
START=$(date +%s.%N)
$BIN --store "$STORE" ingest lerobot "$DATA" --dataset bench > /dev/null
MID=$(date +%s.%N)
VIDEO_FLAG=$([ "$MODE" = video ] && echo av1 || echo none)
$BIN --store "$STORE" export lerobot --dataset bench --out "bench-data/$NAME-export" --video "$VIDEO_FLAG" > /dev/null
END=$(date +%s.%N)

python3 - "$READ" "$WRITE" "$START" "$MID" "$END" "$EPISODES" "$FRAMES" "$SIZE" "$MODE" "$MB" "$(nproc)" <<'PY' | tee "$OUT"
import json, sys
read, write = json.loads(sys.argv[1]), json.loads(sys.argv[2])
start, mid, end = map(float, sys.argv[3:6])
episodes, frames, size, mode, mb, cores = sys.argv[6:]
n = read["frames"]
ingest, export = mid - start, end - mid
print(f"dataset: {episodes} episodes x {frames} frames, two {size} px cameras, {mode} ({mb} MB), {cores} cores")
print(f"ingest lerobot: {n / ingest:.0f} frames/s ({ingest:.2f} s); "
      f"LeRobotDataset iteration: {read['frames_per_s']} frames/s ({read['seconds']:.2f} s); "
      f"ratio {read['seconds'] / ingest:.2f}x")
print(f"export lerobot: {n / export:.0f} frames/s ({export:.2f} s); "
      f"lerobot writer: {write['frames_per_s']} frames/s ({write['seconds']:.2f} s); "
      f"ratio {write['seconds'] / export:.2f}x")
PY
