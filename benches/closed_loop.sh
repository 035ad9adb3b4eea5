#!/usr/bin/env bash
# Closed-loop success in the real LIBERO-Spatial simulator, honest protocol, on
# scripted-expert demos with the built-in encoder: RAID, direct and kNN with the
# kNN world model, and RAID with the latent forward model.
#
#   bash benches/closed_loop.sh [INIT_STATES_PER_TASK] [DEMOS_PER_TASK]   (default 3 10)
#
# Demos are collected on init states 0..DEMOS-1; evaluation uses init states
# 40.., which no demo started from. RAIDSTORE_BIN picks the binary (default: a
# release build); STORE the store (default bench-data/closed-loop). Re-running
# reuses what is there: collection and features are ingest no-ops.
set -euo pipefail
cd "$(dirname "$0")/.."
INITS=${1:-3}
DEMOS=${2:-10}
STORE=${STORE:-bench-data/closed-loop}
if [ -z "${RAIDSTORE_BIN:-}" ]; then
  make -s setup-sim
  cargo build --release -q
  RAIDSTORE_BIN=target/release/raidstore
fi
R="$RAIDSTORE_BIN --store $STORE"
OUT="$STORE/closed_loop"
mkdir -p "$OUT"

$R sim collect --tasks 0-9 --episodes "$DEMOS" --workers 2 | tee "$OUT/collect.txt"
$R features --encoder builtin
# every kept demo: the expert may solve fewer than DEMOS of a task
$R bank build scripted --dataset libero_spatial_scripted
train() { $R train --bank scripted --json "$@" | python3 -c 'import json,sys; print(json.load(sys.stdin)["id"])'; }
RAID=$(train --model raid)
DIRECT=$(train --model direct)
KNN=$(train --model knn)
FORWARD=$(train --model forward)
echo "runs: raid $RAID, direct $DIRECT, knn $KNN, forward $FORWARD" | tee "$OUT/runs.txt"

evaluate() { # NAME RUN WORLD
  $R eval --run "$2" --world-model "$3" --tasks 0-9 --episodes "$INITS" --init-states 40-49 \
    --workers 2 --json > "$OUT/$1.json"
  echo "$1 done"
}
evaluate raid_knn "$RAID" knn
evaluate direct_knn "$DIRECT" knn
evaluate knn_knn "$KNN" knn
evaluate raid_forward "$RAID" "forward:$FORWARD"

python3 benches/closed_loop_table.py "$OUT" | tee "$OUT/closed_loop.md"
