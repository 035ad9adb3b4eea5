"""Writes a small LeRobot dataset with lerobot's own writer (LeRobotDataset.create,
add_frame, save_episode), for the tests and benchmarks of `ingest lerobot`.

usage: lerobot_write.py ROOT image|video EPISODES FRAMES SIZE [FPS]

Features follow the Hub's LIBERO conversions: `observation.images.image` and
`observation.images.wrist_image` (SIZE x SIZE RGB), an 8-d `observation.state`
(eef position, axis-angle, two gripper fingers) and a 7-d `action`. Episode e is
task e % 2. Frames, states and actions are drawn from numpy's PCG64 with seed 0, so
a run writes the same values every time; the frames are smooth gradients plus a
moving square, so that video coding keeps them recognisable.
"""

import shutil
import sys

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

STATE_NAMES = ["x", "y", "z", "axis_angle1", "axis_angle2", "axis_angle3", "gripper1", "gripper2"]


def frame(rng, size, t, shift):
    """A gradient image with a square that moves with t."""
    y, x = np.mgrid[0:size, 0:size]
    img = np.stack([(x * 255 // size), (y * 255 // size), np.full_like(x, shift)], axis=-1)
    s = max(2, size // 6)
    o = (t * 2) % (size - s)
    img[o:o + s, o:o + s] = rng.integers(0, 255, 3)
    return img.astype(np.uint8)


def main():
    root, mode, episodes, frames, size = sys.argv[1], sys.argv[2], *map(int, sys.argv[3:6])
    fps = int(sys.argv[6]) if len(sys.argv) > 6 else 20
    video = mode == "video"
    kind = "video" if video else "image"
    features = {
        "observation.images.image": {"dtype": kind, "shape": (size, size, 3), "names": ["height", "width", "channel"]},
        "observation.images.wrist_image": {"dtype": kind, "shape": (size, size, 3), "names": ["height", "width", "channel"]},
        "observation.state": {"dtype": "float32", "shape": (8,), "names": STATE_NAMES},
        "action": {"dtype": "float32", "shape": (7,), "names": ["actions"]},
    }
    shutil.rmtree(root, ignore_errors=True)
    ds = LeRobotDataset.create(repo_id="raidstore/fixture", fps=fps, root=root, features=features,
                               robot_type="panda", use_videos=video)
    rng = np.random.default_rng(0)
    for e in range(episodes):
        for t in range(frames):
            ds.add_frame({
                "observation.images.image": frame(rng, size, t, 40 * e % 255),
                "observation.images.wrist_image": frame(rng, size, t + 3, 200 - 40 * e % 200),
                "observation.state": rng.standard_normal(8).astype(np.float32),
                "action": rng.uniform(-1, 1, 7).astype(np.float32),
                "task": f"pick up the bowl number {e % 2} and place it on the plate",
            })
        ds.save_episode()
    if hasattr(ds, "finalize"):
        ds.finalize()


if __name__ == "__main__":
    main()
