#!/usr/bin/env bash
# The science of issue 34 rerun on a pretrained encoder: the same scripted-expert
# demos as benches/closed_loop_policies.sh (10 per LIBERO-Spatial task from init
# states 0-9, fast frames), with ImageNet EfficientNet-Lite0 features (`effnet-lite0`,
# 1280 dims) beside the built-in encoder's.
#
#   bash benches/effnet_science.sh [STEPS...]   (default: policies diagnostics closed-loop sweep)
#
# policies:    a bank per encoder, then raid, raid-sa, direct and knn trained on each
#              (train's defaults, seed 42); each run's retrieval diagnostics (median
#              top-1 similarity of train and validation queries) land in runs.md.
# diagnostics: the same diagnostics at N = 20 and 50 demos (honest protocol, seed 42),
#              from kNN runs (no training: the neighbours are what is measured).
# closed-loop: the effnet-lite0 runs in `raidstore eval` on the 10 tasks from init
#              states 40-49 (no demo started there), kNN world model, the episodes of
#              the built-in table (benches/results/closed_loop_fast); effnet_table.py
#              compares them policy by policy with exact paired tests.
# sweep:       the honest N-sweep (N = 20, 50, 60 demos), both protocols, 3 seeds, the
#              four models at k = 3, for each encoder. 60 is the most every task can
#              give (`--demos N` takes N / 10 per task; the expert solved task 6 six
#              times); the policies step covers all 96. Also on effnet-lite0-384 (the
#              same features through the export's fixed 1280 x 384 projection), to see
#              whether the projection loses anything; effnet_table.py --sweep puts the
#              three side by side.
#
# Resumable: the demos are collected once, features skip what is encoded, runs and
# evals are kept in the store, and every finished result is copied at once into
# benches/results/effnet_lite0/ (commit it as it arrives). RAIDSTORE_BIN picks the
# binary (default: a release build); STORE the store (default bench-data/closed-loop-fast).
set -euo pipefail
cd "$(dirname "$0")/.."
STEPS=${*:-policies diagnostics closed-loop sweep}
STORE=${STORE:-bench-data/closed-loop-fast}
. benches/sim_bins.sh
R="$RAIDSTORE_BIN --store $STORE"
DATASET=libero_spatial_scripted
RESULTS=benches/results/effnet_lite0
WORK="$STORE/effnet"
mkdir -p "$RESULTS" "$WORK"
[ -f models/effnet-lite0/effnet_lite0.json ] && [ -f models/effnet-lite0-384/effnet_lite0_384.json ] || make models

# The demos of the built-in table: collected once (collect.txt marks them done).
if [ ! -s "$WORK/collect.txt" ]; then
  $R sim collect --tasks 0-9 --episodes 10 --render fast --workers 2 > "$WORK/collect.txt.part"
  mv "$WORK/collect.txt.part" "$WORK/collect.txt"
fi
cp "$WORK/collect.txt" "$RESULTS/collect.txt"
$R features --encoder builtin
$R features --encoder effnet-lite0
$R features --encoder effnet-lite0-384

# train_once NAME ARGS...: `raidstore train ARGS --json` once, kept as $WORK/NAME.json.
train_once() {
  local name=$1; shift
  [ -s "$WORK/$name.json" ] && return
  $R train "$@" --json > "$WORK/$name.json.part"
  mv "$WORK/$name.json.part" "$WORK/$name.json"
}
# bank_once NAME ARGS...: `raidstore bank build NAME ARGS` unless NAME resolves already.
bank_once() {
  local name=$1; shift
  $R bank resolve "$name" > /dev/null 2>&1 || $R bank build "$name" "$@" > /dev/null
}
run_id() { python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["id"])' "$WORK/$1.json"; }

policies() {
  for enc in builtin effnet-lite0; do
    local bank=scripted-${enc}
    bank_once "$bank" --dataset "$DATASET" --encoder "$enc"
    for model in raid raid-sa direct knn; do
      train_once "${enc}_${model}" --bank "$bank" --model "$model"
    done
  done
  python3 benches/effnet_table.py --runs "$WORK" | tee "$RESULTS/runs.md"
}

diagnostics() {
  for enc in builtin effnet-lite0; do
    for n in 20 50; do
      local bank=scripted-${enc}-n${n}
      bank_once "$bank" --dataset "$DATASET" --encoder "$enc" --demos "$n" --seed 42
      train_once "${enc}_knn_n${n}" --bank "$bank" --model knn
    done
  done
  python3 benches/effnet_table.py --diagnostics "$WORK" | tee "$RESULTS/diagnostics.md"
}

closed_loop() {
  for model in raid raid-sa direct knn; do
    local name=${model//-/_}
    evaluate_into "$WORK" "$name" --run "$(run_id "effnet-lite0_$model")" --world-model knn \
      --tasks 0-9 --episodes 10 --init-states 40-49 --workers 2
    cp "$WORK/$name.json" "$RESULTS/$name.json"
  done
  python3 benches/effnet_table.py --closed-loop benches/results/closed_loop_fast "$RESULTS" \
    | tee "$RESULTS/closed_loop.md"
}

sweep() {
  for enc in builtin effnet-lite0 effnet-lite0-384; do
    local out="$RESULTS/sweep_${enc}.txt"
    if [ ! -s "$out" ]; then
      $R sweep --dataset "$DATASET" --encoder "$enc" --demos 20,50,60 --seeds 42,1337,2024 \
        --epochs 30 --protocol both --models direct,knn,raid,raid-sa --k 3 > "$out.part"
      mv "$out.part" "$out"
    fi
    # The sweep's JSON (every cell) sits in the store under its id, the report's title.
    local id; id=$(sed -n '1s/^# Sweep //p' "$out")
    cp "$STORE/sweeps/$id/sweep.json" "$RESULTS/sweep_${enc}.json"
  done
  python3 benches/effnet_table.py --sweep "$RESULTS" | tee "$RESULTS/sweep.md"
}

for step in $STEPS; do
  case "$step" in
    policies) policies ;;
    diagnostics) diagnostics ;;
    closed-loop) closed_loop ;;
    sweep) sweep ;;
    *) echo "unknown step $step (policies, diagnostics, closed-loop, sweep)" >&2; exit 2 ;;
  esac
done
