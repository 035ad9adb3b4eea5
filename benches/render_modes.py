"""Where a LIBERO step's time goes, per render setting, and what each setting
does to the frames and to the physics.

For each setting (cumulative: LIBERO's defaults, then each change of
raidstore's `fast` mode added one at a time) it builds the environment afresh,
sets init state INIT of TASK, and applies the same fixed action sequence
(seeded, within LIBERO's action box) for STEPS steps. It reports ms per step
(whole env.step, and the part spent drawing frames), the PSNR of every frame
against the defaults' frame of the same state, the cosine of the built-in
encoder's 16x16 thumbnail (what its projection reads) against the defaults',
and whether every simulator state is bit-identical to the defaults'.

usage: .venv-sim/bin/python benches/render_modes.py [TASK] [INIT] [STEPS] [SIZE]
(default 0 0 100 128). Prints a Markdown table, then one JSON line.
"""

import json
import math
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "sim", "python"))
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import raidsim_render as render  # noqa: E402
from libero.libero import benchmark, get_libero_path  # noqa: E402
from libero.libero.envs.env_wrapper import ControlEnv  # noqa: E402

SETTINGS = [
    ("LIBERO defaults (faithful)", "faithful", set()),
    ("no MSAA", "fast", {"msaa"}),
    ("+ no reflections", "fast", {"msaa", "reflection"}),
    ("+ low-polygon visual meshes (= fast)", "fast", {"msaa", "reflection", "lowpoly"}),
    ("fast + buffer the frame's size (not kept)", "fast", {"msaa", "reflection", "lowpoly", "buffer"}),
    ("fast + no skybox (not kept)", "fast", {"msaa", "reflection", "lowpoly", "skybox"}),
]
CAMERA = "agentview"


def make_env(task, size):
    bench = benchmark.get_benchmark_dict()["libero_spatial"]()
    t = bench.get_task(task)
    bddl = os.path.join(get_libero_path("bddl_files"), t.problem_folder, t.bddl_file)
    env = ControlEnv(
        bddl_file_name=bddl,
        use_camera_obs=True,
        has_offscreen_renderer=True,
        camera_names=[CAMERA],
        camera_heights=size,
        camera_widths=size,
        hard_reset=False,
    )
    env.seed(0)
    return env, bench.get_task_init_states(task)


def actions(steps):
    rng = np.random.default_rng(0)
    a = rng.uniform(-0.6, 0.6, size=(steps, 7))
    a[:, 6] = np.where(np.arange(steps) < steps // 2, -1.0, 1.0)
    return a


def run(task, init, steps, size, mode, changes):
    env, inits = make_env(task, size)
    render.apply(env, mode, size, changes)
    clock = render.FrameClock(env, [CAMERA])
    np.random.seed(0)
    env.reset()
    env.set_init_state(inits[init])
    frames, states = [], []
    seq = actions(steps)
    for i in range(5):  # warm the GL pipeline; not timed
        obs, _, _, _ = env.step(seq[i])
    clock.take()
    t = time.perf_counter()
    for a in seq[5:]:
        obs, _, _, _ = env.step(a)
        frames.append(np.array(obs[CAMERA + "_image"]))
        states.append(env.get_sim_state().copy())
    seconds = time.perf_counter() - t
    drawn = clock.take()
    env.close()
    n = len(seq) - 5
    return {"ms_step": 1e3 * seconds / n, "ms_render": 1e3 * drawn / n}, frames, states


def psnr(a, b):
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return math.inf if mse == 0 else 10 * math.log10(255.0**2 / mse)


def thumb(frame):
    img = frame[::-1].astype(np.float64)
    h, w, _ = img.shape
    return (img.reshape(16, h // 16, 16, w // 16, 3).mean(axis=(1, 3)) / 255.0 - 0.5).ravel()


def cosine(a, b):
    return float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))


def main():
    task, init, steps, size = (int(x) for x in (sys.argv[1:] + ["0", "0", "100", "128"][len(sys.argv) - 1 :])[:4])
    rows, base = [], None
    for label, mode, changes in SETTINGS:
        timing, frames, states = run(task, init, steps, size, mode, changes)
        if base is None:
            base = (frames, states)
        identical = all(np.array_equal(s, b) for s, b in zip(states, base[1]))
        rows.append({
            "setting": label,
            **timing,
            "psnr_db_min": min(psnr(f, b) for f, b in zip(frames, base[0])),
            "psnr_db_mean": float(np.mean([min(psnr(f, b), 99.0) for f, b in zip(frames, base[0])])),
            "thumbnail_cosine_min": min(cosine(thumb(f), thumb(b)) for f, b in zip(frames, base[0])),
            "states_bit_identical": identical,
        })
    print(f"libero_spatial task {task}, init state {init}, {steps} steps, {size} px {CAMERA}, "
          f"one process, {os.environ.get('LP_NUM_THREADS', 'default')} llvmpipe threads")
    print("| setting | ms/step | of which drawing | PSNR vs defaults (mean / min) | thumbnail cosine (min) | states identical |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['setting']} | {r['ms_step']:.1f} | {r['ms_render']:.1f} | "
              f"{r['psnr_db_mean']:.1f} / {r['psnr_db_min']:.1f} dB | {r['thumbnail_cosine_min']:.4f} | "
              f"{'yes' if r['states_bit_identical'] else 'NO'} |")
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
