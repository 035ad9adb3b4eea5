#!/usr/bin/env bash
# Benchmark (not a test): `raidstore features` frames/s, in one run, against
#   1. the bare ort session on pre-decoded tensors, same model, same batch
#      (features/examples/bare_ort.rs): the pipeline's overhead, target <= 10%;
#   2. onnxruntime-Python doing the full job: read Parquet, decode, preprocess, run,
#      write (benches/features_peer.py): target >= 3x.
# Usage: benches/features_vs_ort.sh [tiny|gr1|effnet] [DEMOS] [BATCH]
#   tiny:   the checked-in 64x64 conv net (tests/data/onnx), the worst case for overhead;
#   gr1:    GR-1's ViT-B/16 encoder exported from randomly initialised checkpoints with
#           the real shapes (same compute as the real weights);
#   effnet: the pretrained `effnet-lite0` (ImageNet EfficientNet-Lite0, 224 px, 1280
#           dims) that `make setup` installs, run by name (`--encoder effnet-lite0`), and
#           also against the built-in encoder on the same frames.
# Environment: CORES (default 2) pins every side to that many cores with taskset when
# the machine has more; PROFILE=debug uses target/debug and builds nothing (to check
# the script itself: debug numbers are not the ones to report).
set -euo pipefail
cd "$(dirname "$0")/.."
MODEL=${1:-gr1}
BATCH=${3:-32}
PROFILE=${PROFILE:-release}
CORES=${CORES:-2}
BIN=./target/$PROFILE/raidstore
PY=.venv/bin/python
mkdir -p bench-data
if [ "$PROFILE" = release ]; then cargo build --release -q --workspace --bins --examples; fi
BARE=./target/$PROFILE/examples/bare_ort
PIN=()
PINNED="all $(nproc) cores"
if [ "$(nproc)" -gt "$CORES" ]; then PIN=(taskset -c "0-$((CORES - 1))"); PINNED="pinned to $CORES of $(nproc) cores"; fi

case "$MODEL" in
  tiny) SPEC=tests/data/onnx/tiny_convnet.toml; DEMOS=${2:-10}; TASKS=10 ;;
  gr1)
    SPEC=bench-data/gr1/gr1_encoder.json; DEMOS=${2:-4}; TASKS=1
    if [ ! -f "$SPEC" ]; then
      $PY features/export/make_random_checkpoints.py bench-data/gr1-ck
      $PY features/export/export_gr1.py --gr1 bench-data/gr1-ck/snapshot_ABCD.pt \
        --mae bench-data/gr1-ck/mae_pretrain_vit_base.pth --out bench-data/gr1 --no-check
    fi ;;
  effnet)
    SPEC=models/effnet-lite0/effnet_lite0.json; DEMOS=${2:-10}; TASKS=1
    [ -f "$SPEC" ] || make models ;;
  *) echo "usage: $0 [tiny|gr1|effnet] [DEMOS] [BATCH]" >&2; exit 2 ;;
esac
# What `features --encoder` is given: the pretrained encoder by its name, others by spec.
ENCODER=$SPEC
if [ "$MODEL" = effnet ]; then ENCODER=effnet-lite0; fi

DATA=bench-data/feat_synth_${TASKS}x${DEMOS}
BASE=bench-data/feat-store-${TASKS}x${DEMOS}
[ -d "$DATA" ] || $BIN synth --out "$DATA" --tasks "$TASKS" --demos "$DEMOS" --seed 2 > /dev/null
[ -d "$BASE" ] || $BIN --store "$BASE" ingest libero "$DATA" > /dev/null
FRAMES=$($BIN --store "$BASE" sql "SELECT count(*) AS n FROM steps" --format csv | tail -1)
echo "model $MODEL ($SPEC), $FRAMES frames (128x128), batch $BATCH, $PROFILE build, $PINNED"

# Each side runs once; the store is copied fresh so raidstore encodes every frame.
fresh() {
  rm -rf bench-data/feat-store-run && cp -r "$BASE" bench-data/feat-store-run
  cat bench-data/feat-store-run/tables/steps/*.parquet > /dev/null
}
fresh
OURS=$("${PIN[@]}" $BIN --store bench-data/feat-store-run features --encoder "$ENCODER" --batch "$BATCH" | tail -1)
echo "raidstore features: $OURS"
BARE_OUT='{"frames_per_s": null}'
if [ -x "$BARE" ]; then
  BARE_OUT=$("${PIN[@]}" $BARE "$SPEC" "$FRAMES" "$BATCH")
  echo "bare ort session (pre-decoded tensors): $BARE_OUT"
else
  echo "bare ort session: $BARE not built, skipped"
fi
PEER=$("${PIN[@]}" $PY benches/features_peer.py "$BASE" "$SPEC" bench-data/feat-peer.parquet "$BATCH")
echo "onnxruntime-Python full job: $PEER"
BUILTIN=""
if [ "$MODEL" = effnet ]; then
  fresh
  BUILTIN=$("${PIN[@]}" $BIN --store bench-data/feat-store-run features --encoder builtin --batch "$BATCH" | tail -1)
  echo "raidstore features --encoder builtin: $BUILTIN"
fi

python3 - "$OURS" "$BARE_OUT" "$PEER" "$BUILTIN" "$MODEL" <<'PY'
import json, re, sys
rate = lambda line: float(re.search(r"\(([\d.]+) frames/s\)", line).group(1))
ours = rate(sys.argv[1])
bare = json.loads(sys.argv[2])["frames_per_s"]
peer = json.loads(sys.argv[3])["frames_per_s"]
target = "1x" if sys.argv[5] == "effnet" else "3x"
print(f"frames/s: raidstore {ours:.1f}, bare ort {bare or float('nan'):.1f}, onnxruntime-Python {peer:.1f}")
if bare:
    print(f"pipeline overhead vs bare ort: {100 * (1 - ours / bare):.1f}% (target <= 10%)")
print(f"ratio vs onnxruntime-Python full job: {ours / peer:.2f}x (target >= {target})")
if sys.argv[4]:
    builtin = rate(sys.argv[4])
    print(f"built-in encoder {builtin:.1f} frames/s: effnet-lite0 costs {builtin / ours:.1f}x its time per frame")
PY
