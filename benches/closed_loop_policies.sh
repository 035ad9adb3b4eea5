#!/usr/bin/env bash
# A closed-loop table that can separate policies: RAID, RAID-SA, direct and kNN,
# each on every LIBERO-Spatial task from the same 10 held-out init states per
# task (100 episodes per policy), kNN world model, built-in encoder, frames drawn
# in the bank's mode (`--render auto`). The table gives Wilson 95% intervals and
# exact paired (McNemar) tests of RAID against direct and against kNN.
#
#   bash benches/closed_loop_policies.sh [RENDER] [EVAL_INITS] [DEMOS]
#   (default fast 40-49 10)
#
# Demos: the scripted expert on init states 0..DEMOS-1 of each task, drawn in
# RENDER mode; the evals start from EVAL_INITS, which no demo started from (eval
# refuses seen init states). Resumable: the demos are collected once
# (collect.txt), the runs trained once (runs.env), and each finished eval is kept.
# TRAIN_ONLY=1 stops after training. RAIDSTORE_BIN picks the binary (default: a release build); STORE the store
# (default bench-data/closed-loop-$RENDER).
set -euo pipefail
cd "$(dirname "$0")/.."
RENDER=${1:-fast}
EVAL_INITS=${2:-40-49}
DEMOS=${3:-10}
STORE=${STORE:-bench-data/closed-loop-$RENDER}
. benches/sim_bins.sh
R="$RAIDSTORE_BIN --store $STORE"
OUT="$STORE/policies"
mkdir -p "$OUT"

if [ ! -s "$OUT/collect.txt" ]; then
  $R sim collect --tasks 0-9 --episodes "$DEMOS" --render "$RENDER" --workers 2 > "$OUT/collect.txt.part"
  mv "$OUT/collect.txt.part" "$OUT/collect.txt"
fi
cat "$OUT/collect.txt"
if [ ! -s "$OUT/runs.env" ]; then
  $R features --encoder builtin
  $R bank build scripted --dataset libero_spatial_scripted
  train() { $R train --bank scripted --json "$@" | python3 -c 'import json,sys; print(json.load(sys.stdin)["id"])'; }
  {
    echo "RAID=$(train --model raid)"
    echo "RAID_SA=$(train --model raid-sa)"
    echo "DIRECT=$(train --model direct)"
    echo "KNN=$(train --model knn)"
  } > "$OUT/runs.env.part"
  mv "$OUT/runs.env.part" "$OUT/runs.env"
fi
. "$OUT/runs.env"
echo "runs: raid $RAID, raid-sa $RAID_SA, direct $DIRECT, knn $KNN" | tee "$OUT/runs.txt"
# TRAIN_ONLY=1 stops here (the runs are what the GRPO and speed benchmarks start from).
[ "${TRAIN_ONLY:-0}" = 1 ] && exit 0

N=$(python3 -c "a,b='$EVAL_INITS'.split('-'); print(int(b)-int(a)+1)")
evaluate() { # NAME RUN
  evaluate_into "$OUT" "$1" --run "$2" --world-model knn --tasks 0-9 --episodes "$N" \
    --init-states "$EVAL_INITS" --workers 2
}
evaluate raid "$RAID"
evaluate raid_sa "$RAID_SA"
evaluate direct "$DIRECT"
evaluate knn "$KNN"
python3 benches/closed_loop_policies.py "$OUT" | tee "$OUT/table.md"
