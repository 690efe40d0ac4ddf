"""Environment throughput: env-steps per second of the batched environments at several B.

    python benchmarks/env_throughput.py --json runs/bench/env_throughput.json
    python benchmarks/env_throughput.py --sizes 1 64 1024 4096 --device cuda

A step here is one world advanced by one step, measured through ``env.rollout`` with a fixed
policy and ``break_when_any_done=False`` (so partial resets are included), median of repeats.
"""
from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule

from hhypidrl.envs import AckermannNavEnv, make_leader_env


class ConstantAction(torch.nn.Module):
    """Full throttle, gentle left turn: keeps worlds moving, reaching and leaving."""

    def forward(self, obs):
        return torch.tensor([1.0, 0.3], device=obs.device).expand(*obs.shape[:-1], 2)


def time_rollout(env, policy, steps: int, repeats: int) -> float:
    """Median env-steps/s of ``repeats`` rollouts of ``steps`` steps (after one warm-up)."""
    env.rollout(5, policy, break_when_any_done=False)
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        with torch.no_grad():
            env.rollout(steps, policy, break_when_any_done=False)
        if env.device.type == "cuda":
            torch.cuda.synchronize()
        rates.append(env.batch_size.numel() * steps / (time.perf_counter() - t0))
    return sorted(rates)[len(rates) // 2]


def leader_rows(sizes, device, steps, repeats) -> list[dict]:
    policy = TensorDictModule(ConstantAction(), in_keys=["observation"], out_keys=["action"])
    rows = []
    for B in sizes:
        for transforms in (False, True):
            env = make_leader_env(num_envs=B, device=device) if transforms else AckermannNavEnv(batch_size=[B], device=device)
            rows.append({"env": "leader", "B": B, "transforms": transforms, "leader_policy": "none",
                         "device": str(device), "env_steps_per_s": time_rollout(env, policy, steps, repeats)})
    return rows


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="+", default=[1, 64, 1024, 4096])
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--device", default="cpu")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    rows = leader_rows(args.sizes, torch.device(args.device), args.steps, args.repeats)
    print(f"{'env':10s} {'B':>6s} {'transforms':>10s} {'env-steps/s':>14s}   ({platform.processor() or platform.machine()}, "
          f"{args.threads} thread(s), {args.device})")
    for r in rows:
        print(f"{r['env']:10s} {r['B']:6d} {str(r['transforms']):>10s} {r['env_steps_per_s']:14,.0f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=2))
    return rows


if __name__ == "__main__":
    main()
