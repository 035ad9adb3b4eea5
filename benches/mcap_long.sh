#!/usr/bin/env bash
# Benchmark (not a test): one long MCAP log, the fixture's demo_0 recorded REPEAT times
# over without chunk compression (820 times: 20,500 steps, ~2 GB of raw frames), read by
# `raidstore ingest mcap` and by the Python mcap-ros2-support peer (benches/mcap_peer.py),
# in one run; reports the time ratio and each side's peak resident memory.
# Usage: benches/mcap_long.sh [REPEAT]   (RAIDSTORE_BIN overrides the binary)
set -euo pipefail
cd "$(dirname "$0")/.."
R=${1:-820}
BIN=${RAIDSTORE_BIN:-./target/release/raidstore}
DATA=bench-data/mcap_long_$R
[ -n "${RAIDSTORE_BIN:-}" ] || cargo build --release -q
if [ ! -f "$DATA/long.mcap" ]; then
  mkdir -p "$DATA"
  .venv/bin/python tests/data/libero_to_mcap.py tests/data/libero_spatial_task0_demo.hdf5 demo_0 \
    "$DATA/long.mcap.part" --no-compression --repeat "$R"
  mv "$DATA/long.mcap.part" "$DATA/long.mcap"
fi
MB=$(du -m "$DATA/long.mcap" | cut -f1)
cat "$DATA/long.mcap" > /dev/null
echo "dataset: $DATA/long.mcap (${MB} MB), $(nproc) cores"

rm -rf bench-data/mcap-long-peer-out
/usr/bin/time -f '%M' -o bench-data/peer.rss .venv/bin/python benches/mcap_peer.py "$DATA" bench-data/mcap-long-peer-out > bench-data/peer.json
PEER=$(cat bench-data/peer.json)
echo "peer (mcap-ros2-support + pyarrow): $PEER, peak RSS $(( $(cat bench-data/peer.rss) / 1024 )) MiB"

rm -rf bench-data/mcap-long-store
START=$(date +%s.%N)
/usr/bin/time -f '%M' -o bench-data/ours.rss $BIN --store bench-data/mcap-long-store ingest mcap "$DATA" \
  --image-topic /agentview/image --wrist-image-topic /wrist/image --action-topic /action \
  --joint-topic /joint_states | grep '^ingested'
END=$(date +%s.%N)
echo "raidstore peak RSS $(( $(cat bench-data/ours.rss) / 1024 )) MiB"
python3 - "$PEER" "$START" "$END" <<'PY'
import json, sys
peer = json.loads(sys.argv[1]); ours = float(sys.argv[3]) - float(sys.argv[2])
print(f"raidstore: {peer['mb'] / ours:.1f} MB/s ({ours:.2f} s); peer: {peer['mb_per_s']} MB/s ({peer['seconds']:.2f} s)")
print(f"ratio (peer time / raidstore time): {peer['seconds'] / ours:.2f}x")
PY
