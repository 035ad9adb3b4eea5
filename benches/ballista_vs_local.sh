#!/usr/bin/env bash
# Benchmark (not a test): a group-by over all steps on a Ballista cluster (a
# scheduler and 1, then 2 executors, local processes of this binary) against
# `raidstore sql` in process, same store, same machine, in one run. Each query is
# run REPS times per setting; the median is reported, with the ratios.
# Usage: benches/ballista_vs_local.sh [STORE] [REPS]
# RAIDSTORE_BIN picks the binary (default: the release build).
set -euo pipefail
cd "$(dirname "$0")/.."
STORE=${1:-bench-data/raid-sa}
REPS=${2:-3}
BIN=${RAIDSTORE_BIN:-./target/release/raidstore}
[ "$BIN" = ./target/release/raidstore ] && cargo build --release -q --bin raidstore
Q="SELECT e.task_index, count(*) AS steps, count(DISTINCT s.episode_id) AS episodes, \
round(avg(s.action[1]), 6) AS mean_dx, round(max(s.reward), 3) AS max_reward \
FROM steps s JOIN episodes e USING (episode_id) GROUP BY 1 ORDER BY 1"
STEPS=$($BIN --store "$STORE" sql "SELECT count(*) AS n FROM steps" --format csv | tail -1)
echo "store $STORE: $STEPS steps, $(nproc) cores, $BIN"
LOGS=$(mktemp -d)
PIDS=()
cleanup() { for p in "${PIDS[@]}"; do kill "$p" 2>/dev/null || true; done; rm -rf "$LOGS"; }
trap cleanup EXIT

time_query() { # label, extra args...
  local label=$1; shift
  local times=()
  for _ in $(seq "$REPS"); do
    local t0 t1
    t0=$(date +%s.%N)
    $BIN --store "$STORE" sql "$Q" --format csv "$@" > "$LOGS/$label.csv"
    t1=$(date +%s.%N)
    times+=("$(python3 -c "print($t1 - $t0)")")
  done
  python3 -c "import statistics, sys; print(statistics.median(map(float, sys.argv[1:])))" "${times[@]}"
}

LOCAL=$(time_query local)

$BIN cluster scheduler --bind 127.0.0.1:0 > "$LOGS/scheduler.out" 2> "$LOGS/scheduler.err" &
PIDS+=($!)
for _ in $(seq 100); do grep -q "listening on" "$LOGS/scheduler.out" && break; sleep 0.1; done
URL=$(sed -n 's/.*listening on //p' "$LOGS/scheduler.out")
ADDR=${URL#df://}
free_port() { python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
start_executor() {
  local flight grpc
  flight=$(free_port); grpc=$(free_port)
  $BIN cluster executor --scheduler "$ADDR" --port "$flight" --grpc-port "$grpc" \
    --work-dir "$(mktemp -d -p "$LOGS")" > /dev/null 2> "$LOGS/executor-$1.err" &
  PIDS+=($!)
  for _ in $(seq 100); do (echo > /dev/tcp/127.0.0.1/"$grpc") 2>/dev/null && break; sleep 0.1; done
  sleep 1
}
start_executor 1
ONE=$(time_query one --cluster "$URL")
cmp "$LOGS/local.csv" "$LOGS/one.csv" || { echo "1 executor: rows differ" >&2; exit 1; }
start_executor 2
TWO=$(time_query two --cluster "$URL")
cmp "$LOGS/local.csv" "$LOGS/two.csv" || { echo "2 executors: rows differ" >&2; exit 1; }
cat "$LOGS/local.csv"
python3 - "$LOCAL" "$ONE" "$TWO" <<'PY'
import sys
local, one, two = map(float, sys.argv[1:])
print(f"median wall time: raidstore sql {local:.2f} s; Ballista 1 executor {one:.2f} s; 2 executors {two:.2f} s")
print(f"ratio to local: 1 executor {one / local:.2f}x, 2 executors {two / local:.2f}x; 2 executors vs 1: {one / two:.2f}x faster")
PY
