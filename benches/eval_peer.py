"""The peer of `raidstore eval`: the single-process Python loop a user would
otherwise write. LIBERO in-process (same env settings as raidstore's worker:
hard_reset=False, only the policy's camera rendered), the same policy weights
run through PyTorch: the built-in encoder (16x16 area thumbnail, the exported
projection), the kNN world model, cosine top-k retrieval from the bank, and the
RAID / direct / kNN head. Same protocol: reset, init state, 10 no-op steps, then
the policy until success or the step limit.

usage: eval_peer.py POLICY.safetensors SUITE TASKS INIT_STATES MAX_STEPS SIZE
(TASKS, INIT_STATES: comma lists). Prints JSON. Runs in .venv-sim, with the
project venv's torch appended to sys.path (LIBERO pins numpy 1.26).
"""
import hashlib
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
for lib in ("lib/python3.11/site-packages",):
    sys.path.append(os.path.join(HERE, "..", ".venv", lib))
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from safetensors import safe_open  # noqa: E402
from libero.libero import benchmark, get_libero_path  # noqa: E402
from libero.libero.envs.env_wrapper import ControlEnv  # noqa: E402

torch.set_num_threads(1)


class Policy:
    def __init__(self, path):
        with safe_open(path, "pt") as f:
            self.t = {k: f.get_tensor(k) for k in f.keys()}
            meta = f.metadata()
        self.model, self.k, self.camera = meta["model"], int(meta["k"]), meta["camera"]
        g = lambda n: self.t["head." + n]  # noqa: E731
        self.mean_x, self.std_x = g("norm.input_mean"), g("norm.input_std")
        self.a_mean, self.a_std = g("norm.action_mean"), g("norm.action_std")
        self.g = g

    def encode(self, frame):
        img = torch.from_numpy(np.ascontiguousarray(frame[::-1])).float()  # upright
        h, w, _ = img.shape
        thumb = img.reshape(16, h // 16, 16, w // 16, 3).mean(dim=(1, 3)) / 255.0 - 0.5
        return thumb.reshape(1, -1) @ self.t["enc.projection"]

    def trunk(self, p, x):
        g = self.g
        for i in (1, 2):
            x = torch.nn.functional.linear(x, g(f"{p}.l{i}.weight"), g(f"{p}.l{i}.bias"))
            x = torch.nn.functional.layer_norm(x, x.shape[-1:], g(f"{p}.n{i}.weight"), g(f"{p}.n{i}.bias")).relu()
        return torch.nn.functional.linear(x, g(f"{p}.l3.weight"), g(f"{p}.l3.bias"))

    @torch.no_grad()
    def head_input(self, frame):
        """The head's standardised input (f_t, kNN-dreamed f_next) and the k
        retrieved neighbours' z-scored actions (1 x k x 7)."""
        f_t = self.encode(frame)
        u = f_t / f_t.norm().clamp_min(1e-12)
        f_next = self.t["world.next"][int((self.t["world.keys"] @ u[0]).argmax())].reshape(1, -1)
        x = torch.cat([f_t, f_next], dim=1)
        key = x / x.norm().clamp_min(1e-12)
        scores = self.t["bank.keys"] @ key[0]
        top = scores.topk(min(self.k, scores.numel())).indices
        return (x - self.mean_x) / self.std_x, self.t["bank.actions"][top].unsqueeze(0)

    @torch.no_grad()
    def act(self, frame):
        xs, acts = self.head_input(frame)
        if self.model == "knn":
            z = acts.mean(dim=1)
        elif self.model == "direct":
            z = self.trunk("direct.trunk", xs)
        else:
            g = self.g
            trunk = self.trunk("raid.trunk", xs)
            q = torch.nn.functional.linear(xs, g("raid.prior.wq.weight"))
            keys = torch.nn.functional.linear(acts, g("raid.prior.wk.weight"))
            alpha = ((keys @ q.unsqueeze(-1)).squeeze(-1) / q.shape[-1] ** 0.5).softmax(-1)
            prior = (alpha.unsqueeze(-1) * acts).sum(1)
            gate = torch.nn.functional.linear(xs, g("raid.gate.weight"), g("raid.gate.bias")).sigmoid()
            z = gate * trunk + (1 - gate) * prior
        return (z[0] * self.a_std + self.a_mean).clamp(-1, 1).double().numpy()


def main():
    path, suite, tasks, inits, max_steps, size = sys.argv[1:7]
    policy = Policy(path)
    cam = {"agentview": "agentview", "robot0_eye_in_hand": "robot0_eye_in_hand"}[policy.camera]
    bench = benchmark.get_benchmark_dict()[suite]()
    episodes, env_steps, started = [], 0, time.perf_counter()
    for task in map(int, tasks.split(",")):
        t = bench.get_task(task)
        bddl = os.path.join(get_libero_path("bddl_files"), t.problem_folder, t.bddl_file)
        env = ControlEnv(bddl_file_name=bddl, camera_names=[cam], camera_heights=int(size),
                         camera_widths=int(size), hard_reset=False)
        env.seed(0)
        init_states = bench.get_task_init_states(task)
        for i in map(int, inits.split(",")):
            np.random.seed(0)  # as raidstore's worker: nothing carried over from the last episode
            env.reset()
            for robot in env.env.robots:
                robot.gripper.current_action = np.zeros(robot.gripper.dof)
            obs = env.set_init_state(init_states[i])
            for _ in range(10):
                obs, _, _, _ = env.step(np.array([0.0] * 6 + [-1.0]))
                env_steps += 1
            actions, success = [], False
            while len(actions) < int(max_steps) and not success:
                a = policy.act(obs[cam + "_image"])
                obs, _r, done, _ = env.step(a)
                env_steps += 1
                actions.append(a)
                success = bool(env.check_success()) or bool(done)
            sha = hashlib.sha256(np.asarray(actions, dtype="<f8").tobytes()).hexdigest()
            episodes.append({"task": task, "init_state": i, "success": success, "steps": len(actions),
                             "actions_sha256": sha, "first_action": actions[0].tolist() if actions else []})
        env.close()
    seconds = time.perf_counter() - started
    print(json.dumps({"env_steps": env_steps, "seconds": seconds,
                      "env_steps_per_second": env_steps / seconds, "episodes": episodes}))


if __name__ == "__main__":
    main()
