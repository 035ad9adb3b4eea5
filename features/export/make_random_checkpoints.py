"""Writes randomly initialised checkpoints with the real key names and shapes of
`mae_pretrain_vit_base.pth` (['model']: the ViT-B/16 encoder, plus decoder tensors
as in a full pre-training checkpoint) and GR-1's `snapshot_ABCD.pt`
(payload['state_dict'] with `module.`-prefixed keys as saved under DDP), to test
export_gr1.py without the real weights.

Usage: make_random_checkpoints.py OUT_DIR [--rename OLD=NEW] [--drop-gr1 KEY]
"""

import argparse
import os

import timm
import torch


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--rename", action="append", default=[], help="rename an MAE key OLD=NEW")
    ap.add_argument("--drop-gr1", action="append", default=[], help="leave a key out of the GR-1 snapshot")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    torch.manual_seed(1)
    vit = timm.create_model("vit_base_patch16_224", pretrained=False, num_classes=0, global_pool="token")
    mae = dict(vit.state_dict())
    mae["mask_token"] = torch.randn(1, 1, 512)
    mae["decoder_embed.weight"] = torch.randn(512, 768)
    mae["decoder_pred.weight"] = torch.randn(768, 512)
    for r in args.rename:
        old, new = r.split("=")
        mae[new] = mae.pop(old)
    torch.save({"model": mae}, os.path.join(args.out, "mae_pretrain_vit_base.pth"))
    gr1 = {
        "embed_img.weight": torch.randn(384, 768) * 0.02,
        "embed_img.bias": torch.randn(384) * 0.02,
        "embed_hand_img.weight": torch.randn(384, 768) * 0.02,
        "embed_state.weight": torch.randn(384, 768) * 0.02,
        "embed_timestep.weight": torch.randn(10, 384),
        "action_queries.weight": torch.randn(1, 384),
    }
    for k in args.drop_gr1:
        del gr1[k]
    state = {f"module.{k}": v for k, v in gr1.items()}
    torch.save({"state_dict": state, "epoch": 0}, os.path.join(args.out, "snapshot_ABCD.pt"))


if __name__ == "__main__":
    main()
