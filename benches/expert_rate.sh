#!/usr/bin/env bash
# The scripted expert's success rate per LIBERO-Spatial task in the real simulator
# (no cameras): bash benches/expert_rate.sh [TASKS] [INIT_STATES], default 0-9 10.
set -euo pipefail
cd "$(dirname "$0")/.."
make -s setup-sim
cargo run --release -q -p raid-sim --example expert_rate -- "${1:-0-9}" "${2:-10}"
