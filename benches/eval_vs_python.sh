#!/usr/bin/env bash
# Environment steps/s of `raidstore eval --workers 2`, in both render modes,
# against the single-process Python loop a user would otherwise write
# (benches/eval_peer.py: LIBERO in-process at its defaults, the same policy
# weights through PyTorch), same run, episodes, camera and step limit, as whole
# processes, in one run. Also checks both compute the same first action, and
# reports the policy latency per step by stage and where a step's time goes.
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
# Whole processes, wall clock from start to exit.
timed() { local t0; t0=$(date +%s.%N); "$@"; python3 -c "print($(date +%s.%N) - $t0)"; }
for MODE in faithful fast; do
  timed "$RAIDSTORE_BIN" --store "$STORE" eval --run "$RUN" --tasks "$TASKS" --init-states "$INITS" \
    --episodes "$N" --max-steps "$MAX" --workers 2 --render "$MODE" --json > "$OUT/ours_$MODE.out"
done
timed .venv-sim/bin/python benches/eval_peer.py "$OUT/policy.safetensors" libero_spatial "$TASKS" "$INITS" "$MAX" 128 \
  2>/dev/null > "$OUT/peer.out"
python3 - "$OUT" "$STORE" <<'PY'
import json, sys, pathlib
out, store = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
def load(name):
    text = (out / name).read_text().rstrip().splitlines()
    wall = float(text[-1])
    body = "\n".join(text[:-1])
    return json.loads(body[body.index("{"):] if name.startswith("ours") else text[-2]), wall
peer, peer_wall = load("peer.out")
peer_rate = peer["env_steps"] / peer_wall
print(f"python loop, LIBERO defaults (1 process): {peer['env_steps']} env steps in {peer_wall:.1f} s = {peer_rate:.2f} steps/s")
rates = {}
for mode in ("faithful", "fast"):
    ours, wall = load(f"ours_{mode}.out")
    rates[mode] = ours["timing"]["env_steps"] / wall
    p = ours["timing"].get("per_step", {})
    print(f"raidstore eval --render {mode} --workers 2: {ours['timing']['env_steps']} env steps in {wall:.1f} s = "
          f"{rates[mode]:.2f} steps/s = {rates[mode] / peer_rate:.2f}x the python loop; per step: render "
          f"{p.get('render_ms', 0):.1f} ms, physics {p.get('physics_ms', 0):.1f} ms, policy {p.get('policy_ms', 0):.2f} ms, "
          f"ipc {p.get('ipc_ms', 0):.1f} ms")
print(f"fast / faithful: {rates['fast'] / rates['faithful']:.2f}x; fast / python loop: "
      f"{rates['fast'] / peer_rate:.2f}x (target >= 5x)")
ours, _ = load("ours_faithful.out")
acts = json.loads((store / "runs" / ours["id"] / "episodes.json").read_text())
diff = max(abs(a - b) for o, p in zip(acts, peer["episodes"]) if o["actions"] and p["first_action"]
           for a, b in zip(o["actions"][0], p["first_action"]))
print(f"first action, ours vs the PyTorch peer: max |diff| {diff:.2e} over {len(acts)} episodes")
PY
