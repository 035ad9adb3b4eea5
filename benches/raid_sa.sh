#!/usr/bin/env bash
# RAID beyond the paper, measured honestly on real simulator demonstrations:
# scripted-expert demos of the 10 LIBERO-Spatial tasks, built-in encoder.
#
#   bash benches/raid_sa.sh [EVAL_EPISODES_PER_TASK] [EPOCHS]   (default 2 30)
#
# 1. Collect 10 solved demos per task (init states 0-9, topped up from 10-19 for
#    a task the expert does not always solve). COLLECT=0 skips it.
# 2. Offline: the N-sweep (N = 20, 50, 100 demos over the 10 tasks; N = 10 is one
#    demo per task, which leaves a task's split no validation demo, so the bank
#    refuses it), both protocols, seeds 42/1337/2024: direct, knn, raid and raid-sa
#    at k = 3; then raid-sa at k = 1, 5, 10 under the honest protocol (a second
#    sweep); raid_sa_table.py merges them and names raid-sa's best k per N.
# 3. Closed loop: the seed-42 runs of the honest N = 100 bank, raid-sa at its best
#    k there, raid and direct, each in `raidstore eval` on the 10 tasks from init
#    states 40.. (no demo started there), kNN world model.
#
# RAIDSTORE_BIN picks the binary (default: a release build); STORE the store
# (default bench-data/raid-sa). Rerunning goes on where it stopped: finished sweep
# cells and evals are kept.
set -euo pipefail
cd "$(dirname "$0")/.."
EPISODES=${1:-2}
EPOCHS=${2:-30}
STORE=${STORE:-bench-data/raid-sa}
. benches/sim_bins.sh
R="$RAIDSTORE_BIN --store $STORE"
OUT="$STORE/raid_sa"
DATASET=libero_spatial_scripted
mkdir -p "$OUT"

if [ "${COLLECT:-1}" != 0 ]; then
  $R sim collect --tasks 0-9 --episodes 10 --workers 2 | tee "$OUT/collect.txt"
  # Top up the tasks with fewer than 10 solved demos from init states 10-19.
  for t in $(python3 benches/raid_sa_table.py --short "$OUT/collect.txt"); do
    task=${t%%:*}; missing=${t##*:}
    $R sim collect --tasks "$task" --episodes $((2 * missing)) --init-states 10-19 --workers 2 \
      | tee -a "$OUT/collect.txt"
  done
fi
$R features --encoder builtin

SWEEP="sweep --dataset $DATASET --demos 20,50,100 --seeds 42,1337,2024 --epochs $EPOCHS"
$R $SWEEP --protocol both --models direct,knn,raid,raid-sa --k 3 | tee "$OUT/sweep_k3.txt"
$R $SWEEP --protocol honest --models raid-sa --k 1,5,10 | tee "$OUT/sweep_sa_k.txt"
sweep_dir() { sed -n 's/^sweep \([0-9a-f]*\):.*/\1/p' "$1"; }
A="$STORE/sweeps/$(sweep_dir "$OUT/sweep_k3.txt")/sweep.json"
B="$STORE/sweeps/$(sweep_dir "$OUT/sweep_sa_k.txt")/sweep.json"
python3 benches/raid_sa_table.py --offline "$A" "$B" | tee "$OUT/offline.md"

# Closed loop: the seed-42 runs on the honest N = 100 bank.
eval $(python3 benches/raid_sa_table.py --closed-loop-runs "$A" "$B")
echo "closed loop: raid-sa k=$SA_K $SA_RUN, raid $RAID_RUN, direct $DIRECT_RUN" | tee "$OUT/runs.txt"
evaluate() { # NAME RUN
  evaluate_into "$OUT" "$1" --run "$2" --world-model knn --tasks 0-9 --episodes "$EPISODES" \
    --init-states 40-49 --workers 2
}
evaluate raid_sa "$SA_RUN"
evaluate raid "$RAID_RUN"
evaluate direct "$DIRECT_RUN"
python3 benches/raid_sa_table.py --closed-loop "$OUT" | tee "$OUT/closed_loop.md"
