#!/usr/bin/env bash
# Benchmark (not a test): epoch time of `raidstore train --model raid` vs the RAID
# reference's PyTorch loop (dense top-k retrieval per batch inside the loop), same
# model, batch and bank payload, CPU, in one run.
# Usage: benches/train_vs_pytorch.sh [TASKS DEMOS EPOCHS]   (default: 10 50 20)
# The peer needs full PyTorch: the project venv has torch==2.13.0 (for the GR-1 export).
set -euo pipefail
cd "$(dirname "$0")/.."
TASKS=${1:-10}; DEMOS=${2:-50}; EPOCHS=${3:-20}; BATCH=256; SEED=42
PY=.venv/bin/python
cargo build --release -q --workspace --bins --examples
BIN=./target/release/raidstore
DATA=bench-data/train-src-$TASKS-$DEMOS
STORE=bench-data/train-store-$TASKS-$DEMOS
if [ ! -d "$STORE" ]; then
  $BIN synth --out "$DATA" --tasks "$TASKS" --demos "$DEMOS" --seed 0 >/dev/null
  $BIN --store "$STORE" ingest libero "$DATA" >/dev/null
  $BIN --store "$STORE" features >/dev/null
fi
$BIN --store "$STORE" bank build bench --dataset synthetic_libero --demos-per-task "$DEMOS" | sed -n 1p
ID=$($BIN --store "$STORE" bank resolve bench)
echo "$(nproc) cores; bank bench@${ID:0:12}; $EPOCHS epochs, batch $BATCH"
OURS=$($BIN --store "$STORE" train --bank "bench@$ID" --model raid --epochs "$EPOCHS" --batch $BATCH --seed $SEED --json)
$BIN --store "$STORE" bank export "bench@$ID" --out "$STORE/bench-payload.arrow" >/dev/null
PEER=$($PY benches/train_torch_ref.py "$STORE/bench-payload.arrow" "$EPOCHS" $BATCH $SEED)
echo "$PEER"
python3 - "$OURS" "$PEER" <<'PY'
import json, sys
o, p = json.loads(sys.argv[1]), json.loads(sys.argv[2])
ot, pt = o["timing"]["seconds_per_epoch"], p["seconds_per_epoch"]
ov, pv = o["metrics"]["best_val_mse"], p["best_val_mse"]
print(f"raidstore: {ot:.3f} s/epoch (+ {o['timing']['retrieval_seconds']:.2f} s retrieval once), best val MSE {ov:.4f}, {o['timing']['torch_threads']} threads")
print(f"pytorch reference: {pt:.3f} s/epoch, best val MSE {pv:.4f}, {p['threads']} threads")
print(f"epoch time ratio (reference / raidstore): {pt / ot:.2f}x (target >= 5x); val MSE ratio {ov / pv:.3f} (target 0.95-1.05)")
PY
