"""Export GR-1's visual feature path to ONNX for `raidstore features`.

    image (N, 3, 224, 224), ImageNet-normalised
      -> MAE ViT-B/16 (timm's `vit_base_patch16_224`, weights from the MAE checkpoint)
      -> class token after the final LayerNorm (768)
      -> GR-1's `embed_img` Linear 768 -> 384 (weights from the GR-1 checkpoint)
      -> feature (N, 384)

Usage:
    .venv/bin/python features/export/export_gr1.py \
        --gr1 snapshot_ABCD.pt --mae mae_pretrain_vit_base.pth --out models/gr1

writes models/gr1/gr1_encoder.onnx and models/gr1/gr1_encoder.json (the encoder spec:
224x224 bicubic, x/255, ImageNet mean/std, upright frames, NCHW), then checks ONNX
Runtime's output against the PyTorch module's on random images (max |diff| <= 1e-4,
else it fails). Featurise with:

    raidstore features --encoder models/gr1/gr1_encoder.json --name gr1

Upstream loads both checkpoints with `strict=False`, so a renamed or missing key
silently stays randomly initialised. This script refuses that: every ViT parameter
must come from the MAE checkpoint (its decoder, which GR-1 does not use, is the only
thing dropped), and `embed_img.weight`/`embed_img.bias` must be in the GR-1
checkpoint with the right shapes. The ViT is built from timm, not from GR-1's code.
"""

import argparse
import json
import os
import sys

import timm
import torch

from onnx_export import check, export, imagenet_spec

GR1_KEYS = {"embed_img.weight": (384, 768), "embed_img.bias": (384,)}
# Parts of a full MAE pre-training checkpoint that the encoder does not use.
MAE_DECODER_PREFIXES = ("decoder_", "mask_token")
TOLERANCE = 1e-4


class CheckpointError(Exception):
    """A checkpoint does not hold what the export needs."""


class GR1Visual(torch.nn.Module):
    """MAE ViT-B/16 class token followed by GR-1's embed_img."""

    def __init__(self):
        super().__init__()
        self.vit = timm.create_model("vit_base_patch16_224", pretrained=False, num_classes=0, global_pool="token")
        self.embed_img = torch.nn.Linear(768, 384)

    def forward(self, image):
        return self.embed_img(self.vit(image))


def load_checkpoint(path):
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # older checkpoints pickle more than tensors (args, optimiser)
        print(f"{path}: not a weights-only checkpoint, loading it fully (only do this for files you trust)")
        return torch.load(path, map_location="cpu", weights_only=False)


def strip_prefix(state, prefix):
    if state and all(k.startswith(prefix) for k in state):
        return {k[len(prefix):]: v for k, v in state.items()}
    return state


def mae_state(path):
    ckpt = load_checkpoint(path)
    if not isinstance(ckpt, dict) or "model" not in ckpt:
        raise CheckpointError(f"{path}: expected a dict with key 'model' (MAE checkpoint), found {type(ckpt).__name__}")
    state = strip_prefix(dict(ckpt["model"]), "module.")
    dropped = [k for k in state if k.startswith(MAE_DECODER_PREFIXES)]
    for k in dropped:
        del state[k]
    if dropped:
        print(f"{path}: dropped {len(dropped)} MAE decoder tensors (not part of the encoder)")
    return state


def load_vit(vit, state, path):
    expected = vit.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = sorted(k for k in set(expected) & set(state) if tuple(state[k].shape) != tuple(expected[k].shape))
    problems = []
    if missing:
        problems.append(f"missing keys: {', '.join(missing[:10])}{' ...' if len(missing) > 10 else ''} ({len(missing)})")
    if unexpected:
        problems.append(f"unexpected keys: {', '.join(unexpected[:10])}{' ...' if len(unexpected) > 10 else ''} ({len(unexpected)})")
    if wrong:
        problems.append("shape mismatch: " + ", ".join(f"{k} {tuple(state[k].shape)} vs {tuple(expected[k].shape)}" for k in wrong[:10]))
    if problems:
        raise CheckpointError(f"{path}: not a ViT-B/16 MAE encoder: " + "; ".join(problems))
    vit.load_state_dict(state, strict=True)


def gr1_state(path):
    payload = load_checkpoint(path)
    if not isinstance(payload, dict) or "state_dict" not in payload:
        raise CheckpointError(f"{path}: expected a dict with key 'state_dict' (GR-1 snapshot)")
    return strip_prefix(dict(payload["state_dict"]), "module.")


def load_embed(linear, state, path, mae):
    for key, shape in GR1_KEYS.items():
        if key not in state:
            near = [k for k in state if "embed_img" in k or "img" in k][:5]
            raise CheckpointError(f"{path}: missing key {key}" + (f" (similar: {', '.join(near)})" if near else ""))
        if tuple(state[key].shape) != shape:
            raise CheckpointError(f"{path}: {key} has shape {tuple(state[key].shape)}, expected {shape}")
    linear.load_state_dict({"weight": state["embed_img.weight"], "bias": state["embed_img.bias"]}, strict=True)
    # GR-1 snapshots may carry their own (frozen) copy of the MAE: it must be the same.
    copy = {k[len("model_mae."):]: v for k, v in state.items() if k.startswith("model_mae.")}
    differing = [k for k, v in copy.items() if k in mae and not torch.equal(v, mae[k])]
    if differing:
        raise CheckpointError(
            f"{path}: its model_mae copy differs from the MAE checkpoint in {len(differing)} tensors "
            f"(e.g. {differing[0]}): the two checkpoints do not belong together"
        )


def spec(model_file):
    return imagenet_spec("gr1", model_file, 384, 224, "bicubic")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--gr1", required=True, help="GR-1 checkpoint (snapshot_ABCD.pt, payload['state_dict'])")
    ap.add_argument("--mae", required=True, help="MAE ViT-B/16 checkpoint (mae_pretrain_vit_base.pth, ['model'])")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--no-check", action="store_true", help="skip the ONNX Runtime vs PyTorch check")
    args = ap.parse_args(argv)

    torch.manual_seed(0)
    model = GR1Visual().eval()
    try:
        mae = mae_state(args.mae)
        load_vit(model.vit, mae, args.mae)
        load_embed(model.embed_img, gr1_state(args.gr1), args.gr1, mae)
    except (CheckpointError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    os.makedirs(args.out, exist_ok=True)
    onnx_path = os.path.join(args.out, "gr1_encoder.onnx")
    export(model, onnx_path, 224)
    with open(os.path.join(args.out, "gr1_encoder.json"), "w") as f:
        json.dump(spec("gr1_encoder.onnx"), f, indent=2)
        f.write("\n")
    print(f"wrote {onnx_path} and gr1_encoder.json")
    if not args.no_check:
        check(model, onnx_path, 224, TOLERANCE)
    return 0


if __name__ == "__main__":
    sys.exit(main())
