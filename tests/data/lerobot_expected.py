"""Dumps what lerobot's own loader gives for a dataset, for the tests of
`ingest lerobot`: per episode, its task and every frame's action and state, and
the sha256 of each camera's frame as uint8 HWC bytes.

usage: lerobot_expected.py ROOT OUT.json
"""

import hashlib
import json
import sys

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

CAMERAS = ["observation.images.image", "observation.images.wrist_image"]


def main():
    root, out = sys.argv[1], sys.argv[2]
    ds = LeRobotDataset("raidstore/fixture", root=root, video_backend="pyav")
    episodes = {}
    for i in range(len(ds)):
        item = ds[i]
        e = episodes.setdefault(int(item["episode_index"]), {"task": item["task"], "action": [], "state": [],
                                                             **{c: [] for c in CAMERAS}})
        e["action"].append(item["action"].tolist())
        e["state"].append(item["observation.state"].tolist())
        for c in CAMERAS:
            hwc = (item[c].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
            e[c].append(hashlib.sha256(hwc.tobytes()).hexdigest())
    with open(out, "w") as f:
        json.dump([episodes[k] for k in sorted(episodes)], f, indent=1)


if __name__ == "__main__":
    main()
