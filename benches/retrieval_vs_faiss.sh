#!/usr/bin/env bash
# Benchmark (not a test): raid-bank's exact cosine top-k vs FAISS IndexFlatIP on the
# same random unit vectors (d=768, k=3), batched and single queries, in one run.
# Usage: benches/retrieval_vs_faiss.sh [N...]   (default: 25000 100000)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
$PY -c "import faiss" 2>/dev/null || $PY -m pip install -q --disable-pip-version-check -r benches/requirements.txt
cargo build --release -q --workspace --bins --examples   # one feature set for the whole workspace (a -p build re-resolves features and rebuilds the stack)
BIN=./target/release/examples/retrieval_bench
M=${M:-4096}; S=${S:-200}
echo "$(nproc) cores; d=768, k=3, $M batched queries, $S single queries"
for N in "${@:-25000 100000}"; do
  for n in $N; do
    DIR=bench-data/retrieval-$n
    OURS=$($BIN "$DIR" "$n" "$M" "$S")
    echo "$OURS"
    PEER=$($PY benches/retrieval_faiss.py "$DIR" "$n" "$M" "$S")
    echo "$PEER"
    python3 - "$OURS" "$PEER" <<'PY'
import json, sys
rows = [json.loads(l) for a in sys.argv[1:] for l in a.splitlines()]
get = lambda impl, mode, keys=None: next(r for r in rows if r.get("impl") == impl and r["mode"] == mode and (keys is None or r.get("keys") == keys))
ob, fb = get("raidstore", "batched"), get("faiss", "batched")
fs = get("faiss", "single")
print(f"n={ob['n']}: batched QPS raidstore {ob['qps']:.0f} ({ob['gflops']:.0f} GFLOP/s) vs FAISS {fb['qps']:.0f} ({fb['gflops']:.0f} GFLOP/s): {ob['qps'] / fb['qps']:.2f}x (target >= 2x)")
for keys in ("f32", "f16"):
    os_ = get("raidstore", "single", keys)
    print(f"n={ob['n']}: single query raidstore ({keys} keys) {os_['ms_per_query']:.3f} ms vs FAISS 1 thread {fs['ms_per_query']:.3f} ms: {os_['ms_per_query'] / fs['ms_per_query']:.2f}x (target <= 0.5x)")
PY
  done
done
