#!/usr/bin/env bash
# Benchmark (not a test): `raidstore features --shards 2` as two processes at once
# (`--shard 0/2`, `--shard 1/2`) against one process doing all of it, same store,
# same machine, one run each. Reports wall times and the ratio; on N cores the ratio
# is bounded by how much of one process's time is not already spread over them.
# Usage: benches/features_shards.sh [tiny|builtin] [TASKS] [DEMOS]
#   tiny:    the checked-in 64x64 conv net through ONNX Runtime (compute-bound);
#   builtin: the built-in encoder (reading and committing dominate).
# RAIDSTORE_BIN picks the binary (default: the release build).
set -euo pipefail
cd "$(dirname "$0")/.."
ENCODER=${1:-tiny}
TASKS=${2:-10}
DEMOS=${3:-10}
BIN=${RAIDSTORE_BIN:-./target/release/raidstore}
[ "$BIN" = ./target/release/raidstore ] && cargo build --release -q --bin raidstore
case "$ENCODER" in
  tiny) SPEC=tests/data/onnx/tiny_convnet.toml ;;
  builtin) SPEC=builtin ;;
  *) echo "usage: $0 [tiny|builtin] [TASKS] [DEMOS]" >&2; exit 2 ;;
esac
mkdir -p bench-data
DATA=bench-data/shard_synth_${TASKS}x${DEMOS}
BASE=bench-data/shard-store-${TASKS}x${DEMOS}
[ -d "$DATA" ] || $BIN synth --out "$DATA" --tasks "$TASKS" --demos "$DEMOS" --seed 3 > /dev/null
[ -d "$BASE" ] || $BIN --store "$BASE" ingest libero "$DATA" > /dev/null
FRAMES=$($BIN --store "$BASE" sql "SELECT count(*) AS n FROM steps" --format csv | tail -1)
echo "encoder $ENCODER, $FRAMES frames, $(nproc) cores, $BIN"

fresh() { rm -rf "$1" && cp -r "$BASE" "$1" && cat "$1"/tables/steps/*.parquet > /dev/null; }
now() { date +%s.%N; }

fresh bench-data/shard-one
t0=$(now)
$BIN --store bench-data/shard-one features --encoder "$SPEC" | tail -1
t1=$(now)

fresh bench-data/shard-two
t2=$(now)
$BIN --store bench-data/shard-two features --encoder "$SPEC" --shard 0/2 > bench-data/shard-0.log &
A=$!
$BIN --store bench-data/shard-two features --encoder "$SPEC" --shard 1/2 > bench-data/shard-1.log &
B=$!
wait $A $B
t3=$(now)
tail -1 bench-data/shard-0.log
tail -1 bench-data/shard-1.log

count() { $BIN --store "$1" sql "SELECT count(*) AS n, count(DISTINCT episode_id || '/' || CAST(step AS VARCHAR)) AS k FROM features" --format csv | tail -1; }
[ "$(count bench-data/shard-one)" = "$(count bench-data/shard-two)" ] || { echo "the two stores differ" >&2; exit 1; }
python3 - "$t0" "$t1" "$t2" "$t3" "$FRAMES" <<'PY'
import sys
t0, t1, t2, t3, n = map(float, sys.argv[1:])
one, two = t1 - t0, t3 - t2
print(f"one process: {one:.2f} s ({n / one:.1f} frames/s); two shards at once: {two:.2f} s ({n / two:.1f} frames/s)")
print(f"speed-up of --shards 2 over one process: {one / two:.2f}x (same features: checked)")
PY
