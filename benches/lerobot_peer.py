"""The peers of `ingest lerobot` and `export lerobot`: what a user's own script does
with lerobot 0.4.4 (run with .venv-lerobot's Python, offline).

  lerobot_peer.py read ROOT
      iterates `LeRobotDataset(root=ROOT, video_backend="pyav")` over every frame
      and keeps each frame's cameras (uint8 HWC), state and action in numpy arrays,
      as a conversion script does; prints JSON {frames, seconds, frames_per_s}.
  lerobot_peer.py write ROOT EPISODES FRAMES SIZE image|video
      makes the frames of `tests/data/lerobot_write.py` in memory first (not timed),
      then times lerobot's writer (create, add_frame, save_episode, finalize) on
      them; prints the same JSON.
"""
import importlib.util
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

CAMERAS = ["observation.images.image", "observation.images.wrist_image"]


def read(root):
    start = time.perf_counter()
    ds = LeRobotDataset("bench/lerobot", root=root, video_backend="pyav")
    kept = {k: [] for k in CAMERAS + ["observation.state", "action"]}
    for i in range(len(ds)):
        item = ds[i]
        for c in CAMERAS:
            kept[c].append((item[c].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8))
        kept["observation.state"].append(item["observation.state"].numpy())
        kept["action"].append(item["action"].numpy())
    return len(ds), time.perf_counter() - start


def write(root, episodes, frames, size, mode):
    spec = importlib.util.spec_from_file_location(
        "lerobot_write", Path(__file__).resolve().parent.parent / "tests/data/lerobot_write.py")
    w = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(w)
    kind = "video" if mode == "video" else "image"
    features = {
        c: {"dtype": kind, "shape": (size, size, 3), "names": ["height", "width", "channel"]} for c in CAMERAS
    }
    features["observation.state"] = {"dtype": "float32", "shape": (8,), "names": w.STATE_NAMES}
    features["action"] = {"dtype": "float32", "shape": (7,), "names": ["actions"]}
    rng = np.random.default_rng(0)
    made = [[{
        CAMERAS[0]: w.frame(rng, size, t, 40 * e % 255),
        CAMERAS[1]: w.frame(rng, size, t + 3, 200 - 40 * e % 200),
        "observation.state": rng.standard_normal(8).astype(np.float32),
        "action": rng.uniform(-1, 1, 7).astype(np.float32),
        "task": f"pick up the bowl number {e % 2} and place it on the plate",
    } for t in range(frames)] for e in range(episodes)]
    shutil.rmtree(root, ignore_errors=True)
    start = time.perf_counter()
    ds = LeRobotDataset.create(repo_id="bench/lerobot", fps=20, root=root, features=features,
                               robot_type="panda", use_videos=mode == "video")
    for episode in made:
        for f in episode:
            ds.add_frame(f)
        ds.save_episode()
    ds.finalize()
    return episodes * frames, time.perf_counter() - start


def main():
    if sys.argv[1] == "read":
        n, s = read(sys.argv[2])
    else:
        n, s = write(sys.argv[2], *map(int, sys.argv[3:6]), sys.argv[6])
    print(json.dumps({"frames": n, "seconds": round(s, 3), "frames_per_s": round(n / s, 1)}))


if __name__ == "__main__":
    main()
