"""FormationEnv throughput in robot-steps/s (leader + followers per world step), 1 thread.

    python benchmarks/formation_throughput.py [--steps 200]
"""
from __future__ import annotations

import argparse
import time

import torch

from hhypidrl.agents.scripted import PursuitLeader
from hhypidrl.envs import FormationEnv, make_formation_env
from hhypidrl.formation_eval import ZeroResidual


def measure(env, steps: int) -> float:
    policy = ZeroResidual(env.full_action_spec["followers", "action"].shape)
    with torch.no_grad():
        env.rollout(10, policy, break_when_any_done=False)
        t0 = time.perf_counter()
        env.rollout(steps, policy, break_when_any_done=False)
    return (time.perf_counter() - t0) / steps


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--batch", type=int, nargs="+", default=[1, 64, 1024])
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    print("| B | transforms | ms / step | world-steps/s | robot-steps/s (N=3 + leader) |")
    print("|---|---|---|---|---|")
    for b in args.batch:
        for name, env in (("no", FormationEnv(batch_size=[b], leader_policy=PursuitLeader())),
                          ("yes", make_formation_env(num_envs=b, leader_policy=PursuitLeader()))):
            dt = measure(env, args.steps)
            print(f"| {b} | {name} | {1e3 * dt:.2f} | {b / dt:,.0f} | {4 * b / dt:,.0f} |", flush=True)


if __name__ == "__main__":
    main()
