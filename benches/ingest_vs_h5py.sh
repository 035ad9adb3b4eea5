#!/usr/bin/env bash
# Benchmark (not a test): `raidstore ingest libero` vs the h5py + pyarrow peer
# (benches/ingest_peer.py) on the same synthetic dataset, in one run, as a ratio.
# Usage: benches/ingest_vs_h5py.sh [DEMOS_PER_TASK]   (default 12: ~600 MB over 10 files)
set -euo pipefail
cd "$(dirname "$0")/.."
DEMOS=${1:-12}
BIN=./target/release/raidstore
DATA=bench-data/synthetic_libero_$DEMOS
cargo build --release -q
[ -d "$DATA" ] || $BIN synth --out "$DATA" --tasks 10 --demos "$DEMOS" --seed 1
MB=$(du -sm "$DATA" | cut -f1)
cat "$DATA"/*.hdf5 > /dev/null   # both sides read from a warm page cache
echo "dataset: $DATA (${MB} MB, $(ls "$DATA" | wc -l) files), $(nproc) cores"

rm -rf bench-data/peer-out
PEER=$(.venv/bin/python benches/ingest_peer.py "$DATA" bench-data/peer-out)
echo "peer (h5py + pyarrow -> Parquet): $PEER"

rm -rf bench-data/store
START=$(date +%s.%N)
OURS=$($BIN --store bench-data/store ingest libero "$DATA" | grep '^ingested')
END=$(date +%s.%N)
echo "raidstore (HDF5 -> Delta, batched commits): $OURS"

python3 - "$PEER" "$START" "$END" "$MB" <<'PY'
import json, sys
peer = json.loads(sys.argv[1]); ours_s = float(sys.argv[3]) - float(sys.argv[2])
print(f"wall: peer {peer['seconds']:.2f} s, raidstore {ours_s:.2f} s (process start to exit)")
print(f"ratio (peer time / raidstore time): {peer['seconds'] / ours_s:.2f}x")
PY
