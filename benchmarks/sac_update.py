"""SAC optimisation-step cost: TorchRL vs hand-written PyTorch, the follower team with PER, and collection.

    python benchmarks/sac_update.py --json runs/bench/sac_update.json
    python benchmarks/sac_update.py --compile      # also time the update with torch.compile'd SACLoss

``torchrl_ms``: one ``SACAgent.update`` from :func:`hhypidrl.agents.sac.make_sac_agent` (batch 256,
MLPs 2 x 256, obs 8 / act 2 like the leader, learnable alpha, soft target update).
``plain_torch_ms``: the same networks, batch and losses written by hand in plain PyTorch, timed in the
same run. ``followers_ms``: one ``BatchedFollowerTeam.update`` (three followers stacked, one batched step;
obs 20, batch 128 per follower, PER sampling and priority updates included); ``followers_list_ms``: the
same with the list of three learners (``FollowerTeam``); ``one_follower_ms``: one follower's
``SACAgent.update`` alone (batch 128, obs 20). ``*_gflop``: matrix-multiply work of one update, counted
at dispatch; ``*_matmul_ms``: those matrix multiplies alone, replayed on random tensors of the same
shapes (the part no framework can remove). ``collector_frames_per_s``: TorchRL ``Collector`` on the
leader env (8 worlds) with the SAC actor. Times are medians, the variants interleaved; ``*_cpu_ms`` use
process CPU time, which a busy shared machine disturbs less than wall time. ``os.getloadavg()`` is recorded.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from tensordict import TensorDict
from torch import nn
from torch.utils._python_dispatch import TorchDispatchMode

from hhypidrl import cli
from hhypidrl.agents.followers import FollowerTeam
from hhypidrl.agents.per import CriticWeightedSACLoss
from hhypidrl.agents.sac import make_sac_agent
from hhypidrl.agents.team import BatchedFollowerTeam
from hhypidrl.envs import make_leader_env


def random_batch(batch: int, obs_dim: int, act_dim: int) -> TensorDict:
    flag = torch.zeros(batch, 1, dtype=torch.bool)
    return TensorDict({"observation": torch.randn(batch, obs_dim), "action": torch.rand(batch, act_dim) * 2 - 1,
                       "next": {"observation": torch.randn(batch, obs_dim), "reward": torch.randn(batch, 1),
                                "done": flag, "terminated": flag.clone()}}, batch_size=[batch])


def median_ms(fn, iters: int) -> tuple[float, float]:
    """Median wall and CPU milliseconds of ``fn()`` over ``iters`` calls after two warm-up calls."""
    fn()
    fn()
    wall, cpu = [], []
    for _ in range(iters):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return 1e3 * sorted(wall)[iters // 2], 1e3 * sorted(cpu)[iters // 2]


def mlp(n_in: int, n_out: int, hidden: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, n_out))


class PlainSAC:
    """SAC in plain PyTorch with the networks and hyperparameters of ``make_sac_agent``."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int = 256, gamma: float = 0.99, tau: float = 0.005,
                 lr: float = 1e-3, alpha_lr: float = 3e-4):
        self.actor = mlp(obs_dim, 2 * act_dim, hidden)
        self.q = nn.ModuleList([mlp(obs_dim + act_dim, 1, hidden) for _ in range(2)])
        self.q_target = nn.ModuleList([mlp(obs_dim + act_dim, 1, hidden) for _ in range(2)])
        self.q_target.load_state_dict(self.q.state_dict())
        self.log_alpha = torch.zeros((), requires_grad=True)
        self.target_entropy = -float(act_dim)
        self.gamma, self.tau = gamma, tau
        self.opt_actor = torch.optim.Adam(self.actor.parameters(), lr=lr)
        self.opt_q = torch.optim.Adam(self.q.parameters(), lr=lr)
        self.opt_alpha = torch.optim.Adam([self.log_alpha], lr=alpha_lr)

    def sample(self, obs):
        loc, scale = self.actor(obs).chunk(2, -1)
        scale = F.softplus(scale) + 1e-4
        u = loc + scale * torch.randn_like(loc)
        a = torch.tanh(u)
        log_prob = (-((u - loc) / scale) ** 2 / 2 - scale.log() - 0.5 * torch.log(torch.tensor(2 * torch.pi))
                    - torch.log1p(-a.pow(2) + 1e-6)).sum(-1)
        return a, log_prob

    def update(self, obs, act, rew, next_obs, done):
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            a_next, logp_next = self.sample(next_obs)
            x_next = torch.cat((next_obs, a_next), -1)
            q_next_target = torch.min(self.q_target[0](x_next), self.q_target[1](x_next)).squeeze(-1)
            target = rew + self.gamma * (1 - done) * (q_next_target - alpha * logp_next)
        x = torch.cat((obs, act), -1)
        loss_q = sum(F.mse_loss(q(x).squeeze(-1), target) for q in self.q)
        a_pi, logp = self.sample(obs)
        x_pi = torch.cat((obs, a_pi), -1)
        q_pi = torch.min(self.q[0](x_pi), self.q[1](x_pi)).squeeze(-1)
        loss_actor = (alpha * logp - q_pi).mean()
        loss_alpha = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        for opt in (self.opt_actor, self.opt_q, self.opt_alpha):
            opt.zero_grad(set_to_none=True)
        (loss_q + loss_actor + loss_alpha).backward()
        for opt in (self.opt_actor, self.opt_q, self.opt_alpha):
            opt.step()
        with torch.no_grad():
            for p, p_t in zip(self.q.parameters(), self.q_target.parameters()):
                p_t.lerp_(p, self.tau)


def follower_team(obs_dim: int, batch: int, fill: int, hidden: int = 256, learner=BatchedFollowerTeam):
    team = learner(3, obs_dim, hidden=hidden, batch_size=batch, buffer_size=fill)
    for rb in team.buffers:
        rb.extend(random_batch(fill, obs_dim, 2))
    return team


MATMULS = {torch.ops.aten.mm: 0, torch.ops.aten.bmm: 0, torch.ops.aten.addmm: 1, torch.ops.aten.baddbmm: 1}


class MatmulRecorder(TorchDispatchMode):
    """Records the matrix multiplies that reach the kernels: ``(op, operand shapes, kwargs)``."""

    def __init__(self):
        super().__init__()
        self.calls: list[tuple] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func._overloadpacket in MATMULS:
            shapes = [a.shape if isinstance(a, torch.Tensor) else a for a in args]
            self.calls.append((func, shapes, dict(kwargs or {})))
        return func(*args, **(kwargs or {}))


def matmul_work(fn, iters: int) -> tuple[float, float]:
    """``(GFLOP, ms)`` of the matrix multiplies in one ``fn()``: counted, then replayed alone on random
    contiguous tensors of the same shapes (median CPU time)."""
    with MatmulRecorder() as rec:
        fn()
    flop = 0
    replay = []
    for func, shapes, kwargs in rec.calls:
        first = MATMULS[func._overloadpacket]                       # addmm / baddbmm: (bias, left, right)
        left, right = shapes[first], shapes[first + 1]
        flop += 2 * left.numel() * right[-1]
        replay.append((func, [torch.randn(a) if isinstance(a, torch.Size) else a for a in shapes], kwargs))
    return flop / 1e9, median_ms(lambda: [func(*a, **kw) for func, a, kw in replay], iters)[1]


def collector_frames_per_s(agent, num_envs: int, frames_per_batch: int, batches: int) -> float:
    from torchrl.collectors import Collector
    env = make_leader_env(num_envs=num_envs)
    collector = Collector(env, agent.actor, frames_per_batch=frames_per_batch, total_frames=-1)
    times, it = [], iter(collector)
    next(it)
    for _ in range(batches):
        t0 = time.perf_counter()
        next(it)
        times.append(time.perf_counter() - t0)
    collector.shutdown()
    return frames_per_batch / sorted(times)[len(times) // 2]


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--iters", type=int, default=30)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--follower-batch", type=int, default=128)
    p.add_argument("--hidden", type=int, default=256)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--collector-batches", type=int, default=5)
    p.add_argument("--compile", action="store_true",
                   help="also time an agent whose SACLoss is wrapped in torch.compile (about a minute to compile)")
    p.add_argument("--json", type=cli.json_file, default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    out = {"date": datetime.datetime.now().isoformat(timespec="seconds"), "threads": args.threads,
           "machine": f"{platform.machine()} {os.cpu_count()} cores", "torch": torch.__version__,
           "batch": args.batch, "hidden": args.hidden}
    batch = random_batch(args.batch, 8, 2)
    agent = make_sac_agent(8, 2, hidden=args.hidden)
    plain = PlainSAC(8, 2, args.hidden)
    tensors = (batch["observation"], batch["action"], batch["next", "reward"][:, 0], batch["next", "observation"],
               batch["next", "terminated"][:, 0].float())
    team = follower_team(20, args.follower_batch, 4 * args.follower_batch, args.hidden)
    listed = follower_team(20, args.follower_batch, 4 * args.follower_batch, args.hidden, learner=FollowerTeam)
    one = make_sac_agent(20, 2, hidden=args.hidden, loss_cls=CriticWeightedSACLoss)
    one_batch = team.buffers[0].sample()
    step = iter(range(10**9))
    runs = {"torchrl": lambda: agent.update(batch.clone()), "plain_torch": lambda: plain.update(*tensors),
            "followers": lambda: team.update(next(step)), "followers_list": lambda: listed.update(next(step)),
            "one_follower": lambda: one.update(one_batch.clone())}
    if args.compile:
        compiled = make_sac_agent(8, 2, hidden=args.hidden)
        compiled.loss = torch.compile(compiled.loss)
        t0 = time.perf_counter()
        compiled.update(batch.clone())
        out["compile_warmup_s"] = time.perf_counter() - t0
        runs["torchrl_compiled"] = lambda: compiled.update(batch.clone())
    for _ in range(2):  # interleave the measured variants so load changes hit all of them
        for name, fn in runs.items():
            wall, cpu = median_ms(fn, args.iters // 2)
            out.setdefault(f"{name}_ms_all", []).append(wall)
            out.setdefault(f"{name}_cpu_ms_all", []).append(cpu)
    for name in runs:
        out[f"{name}_ms"] = min(out.pop(f"{name}_ms_all"))
        out[f"{name}_cpu_ms"] = min(out.pop(f"{name}_cpu_ms_all"))
    for name in ("torchrl", "followers"):
        out[f"{name}_gflop"], out[f"{name}_matmul_ms"] = matmul_work(runs[name], args.iters)
    out["torchrl_over_plain"] = out["torchrl_cpu_ms"] / out["plain_torch_cpu_ms"]
    out["followers_over_torchrl"] = out["followers_cpu_ms"] / out["torchrl_cpu_ms"]
    out["followers_list_over_torchrl"] = out["followers_list_cpu_ms"] / out["torchrl_cpu_ms"]
    out["followers_over_list"] = out["followers_cpu_ms"] / out["followers_list_cpu_ms"]
    out["followers_over_one_follower"] = out["followers_cpu_ms"] / out["one_follower_cpu_ms"]
    out["gflop_followers_over_torchrl"] = out["followers_gflop"] / out["torchrl_gflop"]
    out["collector_frames_per_s"] = collector_frames_per_s(agent, 8, 1000, args.collector_batches)
    out["loadavg"] = os.getloadavg()[0]
    for k, v in out.items():
        print(f"{k:28s} {v:.3f}" if isinstance(v, float) else f"{k:28s} {v}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
