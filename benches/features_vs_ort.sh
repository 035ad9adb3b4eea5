#!/usr/bin/env bash
# Benchmark (not a test): `raidstore features` frames/s, in one run, against
#   1. the bare ort session on pre-decoded tensors, same model, same batch
#      (features/examples/bare_ort.rs): the pipeline's overhead, target <= 10%;
#   2. onnxruntime-Python doing the full job: read Parquet, decode, preprocess, run,
#      write (benches/features_peer.py): target >= 3x.
# Usage: benches/features_vs_ort.sh [tiny|gr1] [DEMOS] [BATCH]
#   tiny: the checked-in 64x64 conv net (tests/data/onnx), the worst case for overhead;
#   gr1:  GR-1's ViT-B/16 encoder exported from randomly initialised checkpoints with
#         the real shapes (same compute as the real weights).
set -euo pipefail
cd "$(dirname "$0")/.."
MODEL=${1:-gr1}
BATCH=${3:-32}
BIN=./target/release/raidstore
PY=.venv/bin/python
mkdir -p bench-data
cargo build --release -q --workspace --bins --examples
BARE=./target/release/examples/bare_ort

case "$MODEL" in
  tiny) SPEC=tests/data/onnx/tiny_convnet.toml; DEMOS=${2:-10}; TASKS=10 ;;
  gr1)
    SPEC=bench-data/gr1/gr1_encoder.json; DEMOS=${2:-4}; TASKS=1
    if [ ! -f "$SPEC" ]; then
      $PY features/export/make_random_checkpoints.py bench-data/gr1-ck
      $PY features/export/export_gr1.py --gr1 bench-data/gr1-ck/snapshot_ABCD.pt \
        --mae bench-data/gr1-ck/mae_pretrain_vit_base.pth --out bench-data/gr1 --no-check
    fi ;;
  *) echo "usage: $0 [tiny|gr1] [DEMOS] [BATCH]" >&2; exit 2 ;;
esac

DATA=bench-data/feat_synth_${TASKS}x${DEMOS}
BASE=bench-data/feat-store-${TASKS}x${DEMOS}
[ -d "$DATA" ] || $BIN synth --out "$DATA" --tasks "$TASKS" --demos "$DEMOS" --seed 2 > /dev/null
[ -d "$BASE" ] || $BIN --store "$BASE" ingest libero "$DATA" > /dev/null
FRAMES=$($BIN --store "$BASE" sql "SELECT count(*) AS n FROM steps" --format csv | tail -1)
echo "model $MODEL ($SPEC), $FRAMES frames (128x128), batch $BATCH, $(nproc) cores"

# Each side runs once; the store is copied fresh so raidstore encodes every frame.
rm -rf bench-data/feat-store-run && cp -r "$BASE" bench-data/feat-store-run
cat bench-data/feat-store-run/tables/steps/*.parquet > /dev/null
OURS=$($BIN --store bench-data/feat-store-run features --encoder "$SPEC" --batch "$BATCH" | tail -1)
echo "raidstore features: $OURS"
BARE_OUT=$($BARE "$SPEC" "$FRAMES" "$BATCH")
echo "bare ort session (pre-decoded tensors): $BARE_OUT"
PEER=$($PY benches/features_peer.py "$BASE" "$SPEC" bench-data/feat-peer.parquet "$BATCH")
echo "onnxruntime-Python full job: $PEER"

python3 - "$OURS" "$BARE_OUT" "$PEER" <<'PY'
import json, re, sys
ours = float(re.search(r"\(([\d.]+) frames/s\)", sys.argv[1]).group(1))
bare = json.loads(sys.argv[2])["frames_per_s"]
peer = json.loads(sys.argv[3])["frames_per_s"]
print(f"frames/s: raidstore {ours:.1f}, bare ort {bare:.1f}, onnxruntime-Python {peer:.1f}")
print(f"pipeline overhead vs bare ort: {100 * (1 - ours / bare):.1f}% (target <= 10%)")
print(f"ratio vs onnxruntime-Python full job: {ours / peer:.2f}x (target >= 3x)")
PY
