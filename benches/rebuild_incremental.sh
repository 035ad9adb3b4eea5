#!/usr/bin/env bash
# Benchmark (not a test): `raidstore rebuild` adding 1 demo to a store of 200
# featurised synthetic demos, against a full rebuild of the same 201 demos into an
# empty store, in one run, as a ratio (target: the incremental one takes <= 5%).
# Both are whole commands (process start to exit) over the same pipeline file:
# ingest, builtin features, statistics, one bank, tags.
#
#   bash benches/rebuild_incremental.sh [DEMOS_PER_TASK]   (default 20: 10 tasks x 20)
#
# RAIDSTORE_BIN picks the binary (default: a release build).
set -euo pipefail
cd "$(dirname "$0")/.."
DEMOS=${1:-20}
if [ -z "${RAIDSTORE_BIN:-}" ]; then
  cargo build --release -q --bin raidstore
  RAIDSTORE_BIN=target/release/raidstore
fi
D=bench-data/rebuild-incremental
mkdir -p "$D"
[ -d "$D/base_$DEMOS" ] || $RAIDSTORE_BIN synth --out "$D/base_$DEMOS" --tasks 10 --demos "$DEMOS" --seed 1
[ -d "$D/extra" ] || $RAIDSTORE_BIN synth --out "$D/extra" --tasks 1 --demos 1 --seed 2
PIPELINE='[[source]]
format = "libero"
paths = ["incoming/*.hdf5"]

[[encoder]]
encoder = "builtin"

[[bank]]
name = "spatial"
dataset = "synthetic_libero"
val_fraction = 0.2'
setup() { # DIR: a fresh store folder with the 200 base demos incoming
  rm -rf "$1"; mkdir -p "$1/incoming"
  cp "$D/base_$DEMOS"/*.hdf5 "$1/incoming/"
  printf '%s\n' "$PIPELINE" > "$1/pipeline.toml"
}
add_extra() { cp "$D/extra/synthetic_task_0_demo.hdf5" "$1/incoming/synthetic_extra_demo.hdf5"; }
rebuild() { $RAIDSTORE_BIN --store "$1/store" rebuild --config "$1/pipeline.toml" --json; }
now() { date +%s.%N; }

INC=$D/incremental FULL=$D/full
setup "$INC"; setup "$FULL"; add_extra "$FULL"
echo "$(nproc) cores; $((10 * DEMOS)) demos in the store, 1 added"
rebuild "$INC" > "$D/first.json"                      # the store of 200 (not timed)
add_extra "$INC"
cat "$INC"/incoming/*.hdf5 "$FULL"/incoming/*.hdf5 > /dev/null   # warm page cache for both
t0=$(now); rebuild "$INC" > "$D/incremental.json"; t1=$(now)
rebuild "$FULL" > "$D/full.json"; t2=$(now)
python3 - "$D" "$t0" "$t1" "$t2" <<'PY'
import json, sys, pathlib
d = pathlib.Path(sys.argv[1]); t0, t1, t2 = map(float, sys.argv[2:5])
inc, full = (json.loads((d / f"{n}.json").read_text()) for n in ("incremental", "full"))
for name, r, wall in (("incremental", inc, t1 - t0), ("full", full, t2 - t1)):
    print(f"{name:>11}: {wall:6.2f} s wall ({r['seconds']:.2f} s in the rebuild), "
          f"{len(r['files_ingested'])} files, {r['episodes_added']} episodes, "
          f"{r['steps_added']} steps, {r['features_added']} features ingested/encoded")
print(f"incremental / full: {100 * (t1 - t0) / (t2 - t1):.1f}% (target <= 5%)")
PY
