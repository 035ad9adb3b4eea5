#!/usr/bin/env bash
# The scripted expert's success rate per LIBERO-Spatial task in the real simulator
# (no cameras): bash benches/expert_rate.sh [TASKS] [N] [LIMIT] [FIRST], default
# 0-9 10 400 0: init states FIRST..FIRST+N-1 of each task, step limit LIMIT (the
# eval's is 220). RAIDSTORE_EXAMPLES picks built examples instead of a release build.
set -euo pipefail
cd "$(dirname "$0")/.."
make -s setup-sim
ARGS=("${1:-0-9}" "${2:-10}" "${3:-400}" "${4:-0}")
if [ -n "${RAIDSTORE_EXAMPLES:-}" ]; then
  "$RAIDSTORE_EXAMPLES/expert_rate" "${ARGS[@]}"
else
  cargo run --release -q -p raid-sim --example expert_rate -- "${ARGS[@]}"
fi
