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
$R bank build scripted --dataset libero_spatial_scripted --demos-per-task "$DEMOS"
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

python3 - "$OUT" <<'PY' | tee "$OUT/closed_loop.md"
import json, sys, pathlib
out = pathlib.Path(sys.argv[1])
rows = [("RAID, kNN world model", "raid_knn"), ("direct, kNN world model", "direct_knn"),
        ("kNN, kNN world model", "knn_knn"), ("RAID, forward world model", "raid_forward")]
evals = {k: json.loads((out / f"{k}.json").read_text()) for _, k in rows}
first = next(iter(evals.values()))
print(f"init states {first['init_states']} per task, step limit {first['max_steps']}\n")
print("| policy | " + " | ".join(f"task {t['task']}" for t in first["tasks"]) + " | all (95% CI) | env steps/s | policy ms/step |")
print("|---" * (len(first["tasks"]) + 4) + "|")
for label, k in rows:
    m = evals[k]
    s = sum(t["successes"] for t in m["tasks"]); n = sum(t["episodes"] for t in m["tasks"])
    z = 1.959963984540054; p = s / n; d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d; h = z * (p * (1 - p) / n + z * z / (4 * n * n)) ** 0.5 / d
    cells = " | ".join(f"{t['successes']}/{t['episodes']}" for t in m["tasks"])
    print(f"| {label} | {cells} | {s}/{n} ({max(0,c-h):.0%}–{min(1,c+h):.0%}) | "
          f"{m['timing']['env_steps_per_second']:.1f} | {m['timing']['policy_ms_mean']:.2f} |")
PY
