#!/usr/bin/env bash
# GRPO in the real simulator, measured: a RAID run (e.g. benches/closed_loop.sh's,
# trained on the scripted demos) is evaluated on task 0, fine-tuned with GRPO for
# UPDATES updates on task 0, and the fine-tuned run evaluated again on the same
# init states. GRPO cycles through init states 0-29 and the evals use 30-49, so
# no eval episode starts from a state GRPO trained on (the demos used 0-9).
#
#   bash benches/grpo_task0.sh STORE RUN [UPDATES] [EVAL_INIT_STATES]
#   (default 50 updates; eval init states 30-49)
#
# Resumable: each finished stage is kept under STORE/grpo_task0/ and skipped on a
# re-run; an unfinished GRPO run continues with `raidstore grpo --resume`.
# RAIDSTORE_BIN picks the binary (default: a release build).
set -euo pipefail
cd "$(dirname "$0")/.."
STORE=$1; RUN=$2; UPDATES=${3:-50}; EVAL_INITS=${4:-30-49}
. benches/sim_bins.sh
R="$RAIDSTORE_BIN --store $STORE"
OUT="$STORE/grpo_task0"; mkdir -p "$OUT"
N=$(python3 -c "a,b='$EVAL_INITS'.split('-'); print(int(b)-int(a)+1)")
evaluate() { # NAME RUN
  evaluate_into "$OUT" "$1" --run "$2" --tasks 0 --episodes "$N" --init-states "$EVAL_INITS" --workers 2
}
evaluate before "$RUN"

GRPO=(--task 0 --group 4 --updates "$UPDATES" --horizon 150 --init-states 0-29 --workers 2 --seed 0)
# The newest GRPO run of RUN in the store with this script's config (its folder
# appears at the first checkpoint); other GRPO runs of RUN, such as
# grpo_vs_python.sh's short ones, are not resumed.
latest() {
  python3 - "$STORE" "$RUN" "$UPDATES" <<'PY'
import json, sys, pathlib
store, run, updates = sys.argv[1], sys.argv[2], int(sys.argv[3])
want = {"task": 0, "group": 4, "horizon": 150, "seed": 0, "updates": updates,
        "init_states": list(range(30))}
runs = []
for m in pathlib.Path(store, "runs").glob("*-grpo-*/manifest.json"):
    d = json.loads(m.read_text())
    config = d.get("config") or {}
    if (d.get("grpo") or {}).get("initial_run") == run and all(
            config.get(k) == v for k, v in want.items()):
        runs.append((d["created_at"], d["id"]))
print(max(runs)[1] if runs else "")
PY
}
ID=$(latest)
if [ -z "$ID" ]; then
  $R grpo --run "$RUN" "${GRPO[@]}" | tee "$OUT/grpo.txt"
  ID=$(latest)
fi
# The run's files are in its current checkpoint generation, which the manifest lists.
run_file() {
  python3 -c "import json, sys; m = json.load(open('$STORE/runs/$ID/manifest.json')); \
print(next(p for p in m['files'] if p.split('/')[-1] == sys.argv[1]))" "$1"
}
done_updates=$(python3 -c "import json; print(len(json.load(open('$STORE/runs/$ID/$(run_file updates.json)'))))")
if [ "$done_updates" -lt "$UPDATES" ]; then
  $R grpo --run "$RUN" "${GRPO[@]}" --resume "$ID" | tee -a "$OUT/grpo.txt"
fi
evaluate after "$ID"

python3 - "$OUT" "$STORE/runs/$ID/$(run_file updates.json)" <<'PY'
import json, sys, pathlib
out, log = pathlib.Path(sys.argv[1]), json.loads(pathlib.Path(sys.argv[2]).read_text())
for name in ("before", "after"):
    t = json.loads((out / f"{name}.json").read_text())["tasks"][0]
    print(f"{name}: {t['successes']}/{t['episodes']} solved "
          f"({t['wilson_low']:.0%}-{t['wilson_high']:.0%} Wilson 95%)")
done = [u for u in log if not u.get("skipped")]
print(f"{len(done)} updates ({len(log) - len(done)} skipped); mean reward per update:")
print(" ".join(f"{u['mean_reward']:.1f}" for u in done))
print("group success per update:", " ".join(f"{u['success_rate']:.2f}" for u in done))
PY
