#!/usr/bin/env bash
# GRPO rollouts/s of `raidstore grpo --workers 2` against the single-process
# Python GRPO loop a user would otherwise write (benches/grpo_peer.py: LIBERO
# in-process, the same RAID policy through PyTorch with autograd and Adam), same
# run, task, group, updates, horizon and camera, in one run. Both are timed as
# whole commands (start-up, rollouts and updates).
#
#   bash benches/grpo_vs_python.sh STORE RUN [TASK] [GROUP] [UPDATES] [HORIZON]
#   (default task 0, group 4, 2 updates, horizon 60)
#
# RUN: a RAID run with the built-in encoder, e.g. benches/closed_loop.sh's
# (its runs.txt). RAIDSTORE_BIN / RAIDSTORE_EXAMPLES pick the binaries
# (default: release builds).
set -euo pipefail
cd "$(dirname "$0")/.."
STORE=$1; RUN=$2; TASK=${3:-0}; GROUP=${4:-4}; UPDATES=${5:-2}; HORIZON=${6:-60}
. benches/sim_bins.sh
OUT=bench-data/grpo-vs-python; mkdir -p "$OUT"
"$EX/export_policy" "$STORE" "$RUN" "$OUT/policy.safetensors" >/dev/null
echo "$(nproc) cores; task $TASK, group $GROUP, $UPDATES updates, horizon $HORIZON, camera 128 px"
now() { date +%s.%N; }
t0=$(now)
"$RAIDSTORE_BIN" --store "$STORE" grpo --run "$RUN" --task "$TASK" --group "$GROUP" \
  --updates "$UPDATES" --horizon "$HORIZON" --init-states 0-49 --workers 2 > "$OUT/ours.txt"
t1=$(now)
.venv-sim/bin/python benches/grpo_peer.py "$OUT/policy.safetensors" libero_spatial "$TASK" \
  "$(seq -s, 0 49)" "$GROUP" "$UPDATES" "$HORIZON" 128 2>/dev/null | tail -n 1 > "$OUT/peer.json"
t2=$(now)
python3 - "$OUT" "$STORE" "$t0" "$t1" "$t2" "$GROUP" "$UPDATES" <<'PY'
import json, sys, pathlib, re
out, store = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
t0, t1, t2 = map(float, sys.argv[3:6]); group, updates = int(sys.argv[6]), int(sys.argv[7])
peer = json.loads((out / "peer.json").read_text())
run = re.search(r"files: (\S+)/", (out / "ours.txt").read_text()).group(1)
log = json.loads((store / run / "updates.json").read_text())
done = [u for u in log if not u.get("skipped")]
ours_n = group * len(done); ours_s = t1 - t0
peer_n, peer_s = peer["rollouts"], t2 - t1
print(f"raidstore grpo --workers 2: {ours_n} rollouts ({len(done)} of {updates} updates) in {ours_s:.1f} s = {ours_n / ours_s:.3f} rollouts/s")
print(f"python GRPO loop (1 process): {peer_n} rollouts in {peer_s:.1f} s = {peer_n / peer_s:.3f} rollouts/s")
print(f"ratio (ours / peer): {(ours_n / ours_s) / (peer_n / peer_s):.2f}x  (target >= 1.5x)")
print("mean reward per update, ours:", [round(u["mean_reward"], 2) for u in log])
print("mean reward per update, peer:", [round(u["mean_reward"], 2) for u in peer["updates"]])
PY
