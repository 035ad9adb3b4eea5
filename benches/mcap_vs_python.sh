#!/usr/bin/env bash
# Benchmark (not a test): `raidstore ingest mcap` vs the Python mcap-ros2-support
# reader decoding the same logs into the same columns (benches/mcap_peer.py), in one run.
# Usage: benches/mcap_vs_python.sh [N_LOGS]   (default 20 logs of ~50 steps, 4 topics)
set -euo pipefail
cd "$(dirname "$0")/.."
N=${1:-20}
BIN=./target/release/raidstore
SRC=bench-data/mcap_src_$N
DATA=bench-data/mcap_$N
cargo build --release -q
if [ ! -d "$DATA" ]; then
  $BIN synth --out "$SRC" --tasks 1 --demos "$N" --seed 2
  mkdir -p "$DATA"
  for i in $(seq 0 $((N - 1))); do
    .venv/bin/python tests/data/libero_to_mcap.py "$SRC/synthetic_task_0_demo.hdf5" "demo_$i" "$DATA/log_$i.mcap" --seed "$i"
  done
fi
MB=$(du -sm "$DATA" | cut -f1)
cat "$DATA"/*.mcap > /dev/null
echo "dataset: $DATA (${MB} MB, $N logs), $(nproc) cores"

rm -rf bench-data/mcap-peer-out
PEER=$(.venv/bin/python benches/mcap_peer.py "$DATA" bench-data/mcap-peer-out)
echo "peer (mcap-ros2-support + pyarrow): $PEER"

rm -rf bench-data/mcap-store
START=$(date +%s.%N)
OURS=$($BIN --store bench-data/mcap-store ingest mcap "$DATA" --image-topic /agentview/image \
  --wrist-image-topic /wrist/image --action-topic /action --joint-topic /joint_states | grep '^ingested')
END=$(date +%s.%N)
echo "raidstore: $OURS"
python3 - "$PEER" "$START" "$END" <<'PY'
import json, sys
peer = json.loads(sys.argv[1]); ours = float(sys.argv[3]) - float(sys.argv[2])
print(f"raidstore: {peer['messages'] / ours:.0f} msgs/s, {peer['mb'] / ours:.1f} MB/s ({ours:.2f} s); "
      f"peer: {peer['msgs_per_s']} msgs/s, {peer['mb_per_s']} MB/s ({peer['seconds']:.2f} s)")
print(f"ratio (peer time / raidstore time): {peer['seconds'] / ours:.2f}x")
PY
