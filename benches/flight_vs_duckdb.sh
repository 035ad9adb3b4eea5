#!/usr/bin/env bash
# Benchmark (not a test): `raidstore serve` queried from Python through ADBC Flight
# SQL, against DuckDB reading the same Parquet files directly, in one run, as a
# ratio (target: within 1.5x); then 8 concurrent ADBC clients for 60 s (queries/s,
# p99 latency, errors). The query: mean first action dimension per task over all
# steps (benches/flight_peer.py).
#
#   bash benches/flight_vs_duckdb.sh [STORE] [CLIENTS] [SECONDS]
#   (default: the full store of benches/rebuild_incremental.sh, 8 clients, 60 s)
#
# RAIDSTORE_BIN picks the binary (default: a release build).
set -euo pipefail
cd "$(dirname "$0")/.."
STORE=${1:-bench-data/rebuild-incremental/full/store}
CLIENTS=${2:-8}; SECONDS_=${3:-60}
if [ -z "${RAIDSTORE_BIN:-}" ]; then
  cargo build --release -q --bin raidstore
  RAIDSTORE_BIN=target/release/raidstore
fi
[ -d "$STORE/tables/steps" ] || { echo "no store at $STORE: run benches/rebuild_incremental.sh first" >&2; exit 1; }
OUT=bench-data/flight; mkdir -p "$OUT"
$RAIDSTORE_BIN --store "$STORE" serve --addr 127.0.0.1:0 > "$OUT/serve.out" 2> "$OUT/serve.err" &
SERVER=$!
trap 'kill $SERVER 2>/dev/null || true' EXIT
for _ in $(seq 100); do grep -q "grpc://" "$OUT/serve.out" && break; sleep 0.1; done
URI=$(grep -o 'grpc://[0-9.:]*' "$OUT/serve.out")
STEPS=$($RAIDSTORE_BIN --store "$STORE" sql "SELECT count(*) AS n FROM steps" --format csv | tail -1)
echo "$(nproc) cores; $STEPS steps; $URI"
.venv/bin/python benches/flight_peer.py "$STORE" "$URI" single 20 | tee "$OUT/single.json"
.venv/bin/python benches/flight_peer.py "$STORE" "$URI" concurrent "$CLIENTS" "$SECONDS_" | tee "$OUT/concurrent.json"
python3 - "$OUT" <<'PY'
import json, sys, pathlib
d = pathlib.Path(sys.argv[1])
s = json.loads((d / "single.json").read_text()); c = json.loads((d / "concurrent.json").read_text())
print(f"ADBC -> raidstore serve: {1000 * s['adbc_s']:.1f} ms median; DuckDB on the Parquet files: "
      f"{1000 * s['duckdb_s']:.1f} ms; ratio {s['adbc_s'] / s['duckdb_s']:.2f}x (target <= 1.5x); "
      f"same rows: {s['same_rows']}")
print(f"{c['clients']} clients x {c['seconds']:.0f} s: {c['qps']:.1f} queries/s, "
      f"p50 {1000 * c['p50_s']:.1f} ms, p99 {1000 * c['p99_s']:.1f} ms, {c['errors']} errors")
PY
