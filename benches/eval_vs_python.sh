#!/usr/bin/env bash
# Environment steps/s of `raidstore eval --workers 2` against the single-process
# Python loop a user would otherwise write (benches/eval_peer.py: LIBERO
# in-process, the same policy weights through PyTorch), same run, episodes,
# camera and step limit, in one run. Also checks both compute the same first
# action, and reports the policy latency per step by stage.
#
#   bash benches/eval_vs_python.sh STORE RUN [TASKS] [INIT_STATES] [MAX_STEPS]
#   (default tasks 0,1; init states 40,41; 100 steps)
#
# STORE and RUN: a run with the built-in encoder, e.g. the RAID run of
# benches/closed_loop.sh (its runs.txt). RAIDSTORE_BIN / RAIDSTORE_EXAMPLES pick
# the binaries (default: release builds).
set -euo pipefail
cd "$(dirname "$0")/.."
STORE=$1; RUN=$2; TASKS=${3:-0,1}; INITS=${4:-40,41}; MAX=${5:-100}
. benches/sim_bins.sh
N=$(echo "$INITS" | tr ',' '\n' | wc -l)
OUT=bench-data/eval-vs-python; mkdir -p "$OUT"
"$EX/export_policy" "$STORE" "$RUN" "$OUT/policy.safetensors" >/dev/null
"$EX/policy_latency" "$STORE" "$RUN" 500 | tee "$OUT/latency.txt"
echo "$(nproc) cores; tasks $TASKS, init states $INITS, $MAX steps, camera 128 px"
"$RAIDSTORE_BIN" --store "$STORE" eval --run "$RUN" --tasks "$TASKS" --init-states "$INITS" \
  --episodes "$N" --max-steps "$MAX" --workers 2 --json > "$OUT/ours.json"
.venv-sim/bin/python benches/eval_peer.py "$OUT/policy.safetensors" libero_spatial "$TASKS" "$INITS" "$MAX" 128 \
  2>/dev/null | tail -n 1 > "$OUT/peer.json"
python3 - "$OUT" "$STORE" <<'PY'
import json, sys, pathlib
out, store = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
ours = json.loads((out / "ours.json").read_text())
peer = json.loads((out / "peer.json").read_text())
ot, pt = ours["timing"]["env_steps_per_second"], peer["env_steps_per_second"]
print(f"raidstore eval --workers 2: {ours['timing']['env_steps']} env steps in {ours['timing']['seconds']:.1f} s = {ot:.2f} steps/s")
print(f"python loop (1 process):    {peer['env_steps']} env steps in {peer['seconds']:.1f} s = {pt:.2f} steps/s")
print(f"ratio (ours / peer): {ot / pt:.2f}x  (target >= 1.5x)")
acts = json.loads((store / "runs" / ours["id"] / "episodes.json").read_text())
diff = max(abs(a - b) for o, p in zip(acts, peer["episodes"]) if o["actions"] and p["first_action"]
           for a, b in zip(o["actions"][0], p["first_action"]))
print(f"first action, ours vs the PyTorch peer: max |diff| {diff:.2e} over {len(acts)} episodes")
PY
