"""Loads two LeRobot datasets with lerobot's own loader (pyav video backend) and
compares them frame by frame, for the round-trip tests of `export lerobot`.

usage: lerobot_compare.py A B

Prints JSON: frames, episodes (in B), the largest action and state differences,
the lowest and the mean per-frame PSNR of each camera (dB; null when every frame
is equal; the mean over the frames' MSE), and
whether every task string matched, and B's `info.json` `raidstore` record if any.
"""

import json
import math
import sys
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

CAMERAS = ["observation.images.image", "observation.images.wrist_image"]


def load(root):
    return LeRobotDataset("raidstore/compare", root=root, video_backend="pyav")


def uint8(t):
    return (t.permute(1, 2, 0).numpy() * 255).round().astype(np.float64)


def main():
    a, b = load(sys.argv[1]), load(sys.argv[2])
    assert len(a) == len(b), f"{len(a)} frames against {len(b)}"
    worst = {"action": 0.0, "observation.state": 0.0}
    psnr = {c: math.inf for c in CAMERAS if c in b.features}
    mse_sum = {c: 0.0 for c in psnr}
    tasks = True
    for i in range(len(a)):
        x, y = a[i], b[i]
        for k in worst:
            worst[k] = max(worst[k], float((x[k] - y[k]).abs().max()))
        for c in psnr:
            mse = float(np.mean((uint8(x[c]) - uint8(y[c])) ** 2))
            mse_sum[c] += mse
            psnr[c] = min(psnr[c], math.inf if mse == 0 else 10 * math.log10(255 ** 2 / mse))
        tasks &= x["task"] == y["task"]
    info = json.loads((Path(sys.argv[2]) / "meta/info.json").read_text())
    print(json.dumps({
        "frames": len(b), "episodes": b.meta.total_episodes, "action_max_diff": worst["action"],
        "state_max_diff": worst["observation.state"], "tasks_equal": tasks,
        "min_psnr": {c: (None if math.isinf(v) else round(v, 2)) for c, v in psnr.items()},
        "mean_psnr": {c: (None if m == 0 else round(10 * math.log10(255 ** 2 * len(b) / m), 2))
                      for c, m in mse_sum.items()},
        "raidstore": info.get("raidstore"),
    }))


if __name__ == "__main__":
    main()
