"""Peer for benches/train_vs_pytorch.sh: the RAID reference's training loop in PyTorch.

Same model (trunk, cross-attention prior, gate, prior dropout/jitter, log_std), same
optimiser (AdamW, cosine, clip 1.0), same batch size, same data (the bank's
payload as `raidstore bank export` writes it, read with pyarrow), but retrieval as the reference does it: a dense
cosine top-k of every batch against the bank's keys, inside the loop (the query's own
episode masked, as raidstore's honest protocol does, so both solve the same problem).

Usage: train_torch_ref.py PAYLOAD.arrow EPOCHS BATCH SEED  -> one JSON line
"""
import json
import math
import sys
import time

import numpy as np
import pyarrow as pa
import torch
import torch.nn as nn
import torch.nn.functional as F

K = 3


def column(t, name, width=None):
    c = t.column(name).combine_chunks()
    if width is None:
        return c.to_numpy(zero_copy_only=False)
    return c.flatten().to_numpy().reshape(-1, width)


class Trunk(nn.Module):
    def __init__(self, i, h=256, p=0.1):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(i, h), nn.LayerNorm(h), nn.ReLU(), nn.Dropout(p),
            nn.Linear(h, h), nn.LayerNorm(h), nn.ReLU(), nn.Dropout(p),
            nn.Linear(h, 7))

    def forward(self, x):
        return self.net(x)


class Raid(nn.Module):
    def __init__(self, i, mean, std, d=64):
        super().__init__()
        self.register_buffer("mean", mean)
        self.register_buffer("std", std)
        self.trunk = Trunk(i)
        self.wq = nn.Linear(i, d, bias=False)
        self.wk = nn.Linear(7, d, bias=False)
        self.gate = nn.Linear(i, 7)
        self.log_std = nn.Parameter(torch.full((7,), -1.0))
        self.scale = 1.0 / math.sqrt(d)

    def forward(self, x, acts, valid):
        x = (x - self.mean) / self.std
        t = self.trunk(x)
        q = self.wq(x).unsqueeze(-1)
        logits = (self.wk(acts) @ q).squeeze(-1) * self.scale
        logits = logits.masked_fill(~valid, -1e9)
        alpha = logits.softmax(-1) * valid.float()
        prior = (alpha.unsqueeze(-1) * acts).sum(1)
        if self.training:
            prior = F.dropout(prior, 0.4, True) + torch.randn_like(prior) * 0.05
        g = torch.sigmoid(self.gate(x))
        return g * t + (1 - g) * prior


def retrieve(qkeys, qeps, bank_keys, bank_eps, bank_acts):
    """Dense cosine top-k with the query's own episode masked (per batch, in the loop)."""
    sims = qkeys @ bank_keys.T
    sims = sims.masked_fill(qeps[:, None] == bank_eps[None, :], -float("inf"))
    score, idx = sims.topk(K, dim=1)
    valid = torch.isfinite(score)
    return bank_acts[idx] * valid.unsqueeze(-1), valid


def main():
    path, epochs, batch, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    torch.manual_seed(seed)
    t = pa.ipc.open_file(pa.memory_map(path)).read_all()
    d = t.schema.field("feat_t").type.list_size
    split = column(t, "split")
    served = column(t, "served").astype(bool)
    _, eps = np.unique(column(t, "episode_id"), return_inverse=True)
    x = np.concatenate([column(t, "feat_t", d), column(t, "feat_next", d)], axis=1).astype(np.float32)
    keys = column(t, "key", 2 * d).astype(np.float32)
    y = column(t, "action_norm", 7).astype(np.float32)
    tr, va = split == "train", split == "val"
    X, Y, KEYS, EPS = (torch.from_numpy(a) for a in (x, y, keys, eps.astype(np.int64)))
    bank_keys, bank_eps, bank_acts = KEYS[served], EPS[served], Y[served]
    xt, yt, kt, et = X[tr], Y[tr], KEYS[tr], EPS[tr]
    xv, yv, kv, ev = X[va], Y[va], KEYS[va], EPS[va]
    model = Raid(2 * d, xt.mean(0), xt.std(0, unbiased=False).clamp_min(1e-6))
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3, betas=(0.9, 0.999), weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=epochs, eta_min=0.0)
    best, times = float("inf"), []
    for _ in range(epochs):
        t0 = time.perf_counter()
        model.train()
        perm = torch.randperm(len(xt))
        for s in range(0, len(xt), batch):
            b = perm[s:s + batch]
            acts, valid = retrieve(kt[b], et[b], bank_keys, bank_eps, bank_acts)
            loss = F.mse_loss(model(xt[b], acts, valid), yt[b])
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
        sched.step()
        model.eval()
        with torch.no_grad():
            se = 0.0
            for s in range(0, len(xv), batch * 4):
                acts, valid = retrieve(kv[s:s + batch * 4], ev[s:s + batch * 4], bank_keys, bank_eps, bank_acts)
                se += ((model(xv[s:s + batch * 4], acts, valid) - yv[s:s + batch * 4]) ** 2).mean(1).sum().item()
            best = min(best, se / len(xv))
        times.append(time.perf_counter() - t0)
    print(json.dumps({
        "impl": "pytorch-reference", "epochs": epochs, "batch": batch,
        "train": int(tr.sum()), "val": int(va.sum()), "served": int(served.sum()),
        "seconds_per_epoch": sum(times) / len(times), "best_val_mse": best,
        "torch": torch.__version__, "threads": torch.get_num_threads(),
    }))


if __name__ == "__main__":
    main()
