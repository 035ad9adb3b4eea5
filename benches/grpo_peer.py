"""The peer of `raidstore grpo`: the single-process Python GRPO loop a user would
otherwise write. LIBERO in-process (the settings of raidstore's worker), the same
RAID policy through PyTorch (benches/eval_peer.py's encoder, kNN world model and
retrieval; the head's parameters as autograd leaves), Gaussian sampling with the
head's log_std, the same shaped reward and the same update: group-relative
advantages (0 for a flat group), -A * mean_t log pi + beta * closed-form KL to a
frozen copy, divided by G, 0.01 * |log_std|^2, Adam, gradient-norm clip, log_std
clamped to [-3, 0].

usage: grpo_peer.py POLICY.safetensors SUITE TASK INIT_STATES GROUP UPDATES HORIZON SIZE
(INIT_STATES: a comma list, cycled one per update). Prints JSON. Runs in .venv-sim,
with the project venv's torch appended to sys.path, as eval_peer.py.
"""
import json
import math
import os
import re
import sys
import time

# torch.optim.Adam imports torch._dynamo, which imports triton; libtriton's LLVM
# segfaults when loaded beside the LLVM that Mesa's EGL (MuJoCo's renderer) already
# loaded into this process. Triton only compiles GPU kernels: mark it absent.
sys.modules["triton"] = None
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from eval_peer import Policy  # noqa: E402  (sets up sys.path and MUJOCO_GL)

import numpy as np  # noqa: E402
import torch  # noqa: E402
from libero.libero import benchmark, get_libero_path  # noqa: E402
from libero.libero.envs.env_wrapper import ControlEnv  # noqa: E402

BETA, LR, CLIP, LOG_STD_PENALTY = 0.08, 1e-5, 0.5, 0.01
LIFT_MARGIN = 0.03


class GaussianRaid(Policy):
    """The RAID head with trainable parameters and a frozen reference copy."""

    def __init__(self, path):
        super().__init__(path)
        assert self.model == "raid", "GRPO needs a RAID run (it has log_std)"
        names = [k for k in self.t if k.startswith("head.raid.")]
        self.params = {k: self.t[k].clone().requires_grad_(True) for k in names}
        self.ref = {k: self.t[k].clone() for k in names}

    def mean(self, p, xs, acts):
        """The head's mean action (z-scored) for a batch of states."""
        g = lambda n: p["head.raid." + n]  # noqa: E731
        h = xs
        for i in (1, 2):
            h = torch.nn.functional.linear(h, g(f"trunk.l{i}.weight"), g(f"trunk.l{i}.bias"))
            h = torch.nn.functional.layer_norm(h, h.shape[-1:], g(f"trunk.n{i}.weight"), g(f"trunk.n{i}.bias")).relu()
        trunk = torch.nn.functional.linear(h, g("trunk.l3.weight"), g("trunk.l3.bias"))
        q = torch.nn.functional.linear(xs, g("prior.wq.weight"))
        keys = torch.nn.functional.linear(acts, g("prior.wk.weight"))
        alpha = ((keys @ q.unsqueeze(-1)).squeeze(-1) / q.shape[-1] ** 0.5).softmax(-1)
        prior = (alpha.unsqueeze(-1) * acts).sum(1)
        gate = torch.nn.functional.linear(xs, g("gate.weight"), g("gate.bias")).sigmoid()
        return gate * trunk + (1 - gate) * prior


def goal_object(bddl_text):
    """The object of the BDDL goal's first (On a b) / (In a b)."""
    goal = bddl_text[bddl_text.index("(:goal"):]
    return re.search(r"\((?:On|In)\s+(\S+)\s+(\S+)\)", goal, re.IGNORECASE).group(1)


def reward(obs, obj, rest_z, env_reward, success):
    """raidstore's shaped reward of one step."""
    p, e = obs[obj + "_pos"], obs["robot0_eef_pos"]
    r = env_reward - 0.5 * float(np.linalg.norm(p - e))
    if p[2] > rest_z + LIFT_MARGIN:
        r += 0.5
    return r + (10.0 if success else 0.0)


def rollout(env, cam, init_state, policy, horizon, gen):
    """One sampled rollout: the head inputs, sampled z, return, success."""
    np.random.seed(0)
    env.reset()
    for robot in env.env.robots:
        robot.gripper.current_action = np.zeros(robot.gripper.dof)
    obs = env.set_init_state(init_state)
    for _ in range(10):
        obs, _, _, _ = env.step(np.array([0.0] * 6 + [-1.0]))
    obj = policy.obj
    rest_z = float(obs[obj + "_pos"][2])
    log_std = policy.params["head.raid.log_std"].detach()
    xs, acts, zs, ret, success = [], [], [], 0.0, False
    done = False
    while len(zs) < horizon and not (done or success):
        x, a = policy.head_input(obs[cam + "_image"])
        with torch.no_grad():
            mu = policy.mean(policy.params, x, a)[0]
        z = mu + log_std.exp() * torch.randn(7, generator=gen)
        action = (z * policy.a_std + policy.a_mean).clamp(-1, 1).double().numpy()
        obs, r, done, _ = env.step(action)
        success = bool(env.check_success())
        ret += reward(obs, obj, rest_z, r, success)
        xs.append(x)
        acts.append(a)
        zs.append(z)
    return torch.cat(xs), torch.cat(acts), torch.stack(zs), ret, success


def advantages(returns):
    r = np.asarray(returns)
    std = r.std()
    return np.zeros_like(r) if std < 1e-6 else (r - r.mean()) / (std + 1e-8)


def update(policy, opt, group):
    """One GRPO step on the group; returns the mean KL."""
    adv = advantages([g[3] for g in group])
    log_std, ref_log_std = policy.params["head.raid.log_std"], policy.ref["head.raid.log_std"]
    loss = LOG_STD_PENALTY * (log_std**2).sum()
    kls = []
    for (xs, acts, zs, _, _), a in zip(group, adv):
        mu = policy.mean(policy.params, xs, acts)
        with torch.no_grad():
            mu_r = policy.mean(policy.ref, xs, acts)
        var = (2 * log_std).exp()
        logp = (-0.5 * (zs - mu) ** 2 / var - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        kl = (ref_log_std - log_std + (var + (mu - mu_r) ** 2) / (2 * (2 * ref_log_std).exp()) - 0.5).sum(-1)
        kls.append(kl.detach())
        loss = loss + (-float(a) * logp.mean() + BETA * kl.mean()) / len(group)
    opt.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(list(policy.params.values()), CLIP)
    opt.step()
    with torch.no_grad():
        log_std.clamp_(-3.0, 0.0)
    return float(torch.cat(kls).mean())


def main():
    path, suite, task, inits, group, updates, horizon, size = sys.argv[1:9]
    started = time.perf_counter()
    policy = GaussianRaid(path)
    cam = policy.camera
    bench = benchmark.get_benchmark_dict()[suite]()
    t = bench.get_task(int(task))
    bddl = os.path.join(get_libero_path("bddl_files"), t.problem_folder, t.bddl_file)
    with open(bddl) as f:
        policy.obj = goal_object(f.read())
    env = ControlEnv(bddl_file_name=bddl, camera_names=[cam], camera_heights=int(size),
                     camera_widths=int(size), hard_reset=False)
    env.seed(0)
    init_states = bench.get_task_init_states(int(task))
    inits = [int(i) for i in inits.split(",")]
    opt = torch.optim.Adam(list(policy.params.values()), lr=LR, betas=(0.9, 0.999))
    gen = torch.Generator().manual_seed(0)
    log, rollouts, steps = [], 0, 0
    for u in range(int(updates)):
        init = inits[u % len(inits)]
        grp = [rollout(env, cam, init_states[init], policy, int(horizon), gen) for _ in range(int(group))]
        rollouts += len(grp)
        steps += sum(len(g[2]) for g in grp)
        kl = update(policy, opt, grp)
        log.append({"update": u + 1, "mean_reward": float(np.mean([g[3] for g in grp])), "kl": kl})
    env.close()
    seconds = time.perf_counter() - started
    print(json.dumps({"rollouts": rollouts, "policy_steps": steps, "seconds": seconds,
                      "rollouts_per_second": rollouts / seconds, "updates": log}))


if __name__ == "__main__":
    main()
