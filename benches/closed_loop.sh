#!/usr/bin/env bash
# Closed-loop success in the real LIBERO-Spatial simulator, honest protocol, on
# scripted-expert demos with the built-in encoder: RAID, direct and kNN with the
# kNN world model, and RAID with the latent forward model.
#
#   bash benches/closed_loop.sh [INIT_STATES_PER_TASK] [DEMOS_PER_TASK]   (default 3 10)
#
# Demos are collected on init states 0..DEMOS-1; evaluation uses init states
# 40.., which no demo started from. COLLECT=0 skips the collection. RAIDSTORE_BIN
# picks the binary (default: a release build); STORE the store (default
# bench-data/closed-loop). Re-running goes on where it stopped: the runs are
# trained once and finished evals are kept.
set -euo pipefail
cd "$(dirname "$0")/.."
INITS=${1:-3}
DEMOS=${2:-10}
STORE=${STORE:-bench-data/closed-loop}
. benches/sim_bins.sh
R="$RAIDSTORE_BIN --store $STORE"
OUT="$STORE/closed_loop"
mkdir -p "$OUT"

# COLLECT=0 reuses the demos already in the store (collection is an ingest no-op,
# but the expert's rollouts would still run again).
if [ "${COLLECT:-1}" != 0 ]; then
  $R sim collect --tasks 0-9 --episodes "$DEMOS" --workers 2 | tee "$OUT/collect.txt"
fi
# Resumable: the runs are trained once (runs.env) and each finished eval is kept.
if [ ! -s "$OUT/runs.env" ]; then
  $R features --encoder builtin
  # every kept demo: the expert may solve fewer than DEMOS of a task
  $R bank build scripted --dataset libero_spatial_scripted
  train() { $R train --bank scripted --json "$@" | python3 -c 'import json,sys; print(json.load(sys.stdin)["id"])'; }
  RAID=$(train --model raid)
  DIRECT=$(train --model direct)
  KNN=$(train --model knn)
  FORWARD=$(train --model forward)
  printf 'RAID=%s\nDIRECT=%s\nKNN=%s\nFORWARD=%s\n' "$RAID" "$DIRECT" "$KNN" "$FORWARD" > "$OUT/runs.env"
fi
. "$OUT/runs.env"
echo "runs: raid $RAID, direct $DIRECT, knn $KNN, forward $FORWARD" | tee "$OUT/runs.txt"

evaluate() { # NAME RUN WORLD
  evaluate_into "$OUT" "$1" --run "$2" --world-model "$3" --tasks 0-9 --episodes "$INITS" \
    --init-states 40-49 --workers 2
}
evaluate raid_knn "$RAID" knn
evaluate direct_knn "$DIRECT" knn
evaluate knn_knn "$KNN" knn
evaluate raid_forward "$RAID" "forward:$FORWARD"

python3 benches/closed_loop_table.py "$OUT" | tee "$OUT/closed_loop.md"
