"""Evaluate a leader policy on deterministic batched episodes (paper Table 3 analogue).

    python recipes/evaluate_leader.py                                   # the shipped checkpoint
    python recipes/evaluate_leader.py --checkpoint runs/x/best.pt --episodes 200 --seed 0 --json out.json
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from hhypidrl import cli
from hhypidrl.agents.leader import SHIPPED_LEADER, load_leader_env_config, load_leader_policy
from hhypidrl.config import LeaderEnvConfig, LeaderRewardConfig
from hhypidrl.evaluation import evaluate_leader, leader_episode_stats
from hhypidrl.plotting.leader import fig_test_trajectories
from hhypidrl.runs import write_json


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", type=Path, default=None, help=f"policy file (default: {SHIPPED_LEADER.name} shipped)")
    p.add_argument("--episodes", type=cli.episodes_type, default=200)
    p.add_argument("--seed", type=cli.seed_type, default=0)
    p.add_argument("--reward", choices=("paper", "potential"), default="paper",
                   help="reward used for the reported average reward (default: the paper's)")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--json", type=Path, default=None, help="write the summary here")
    p.add_argument("--figure", type=Path, default=None, help="write a trajectory figure here (PNG)")
    args = p.parse_args(argv)
    policy = load_leader_policy(args.checkpoint, device=args.device)
    trained = load_leader_env_config(args.checkpoint)
    config = LeaderEnvConfig(world=trained.world, robot=trained.robot, reward=LeaderRewardConfig(mode=args.reward),
                             feasibility=trained.feasibility)
    t0 = time.perf_counter()
    summary, rollout = evaluate_leader(policy, episodes=args.episodes, seed=args.seed, config=config, device=args.device)
    summary["wall_s"] = time.perf_counter() - t0
    summary["checkpoint"] = str(args.checkpoint or SHIPPED_LEADER)
    summary["seed"] = args.seed
    lo, hi = summary["success_rate_ci"]
    print(f"{summary['episodes']} episodes, seed {args.seed}, {summary['wall_s']:.1f} s")
    print(f"  average reward  {summary['avg_reward']:9.2f} ± {summary['avg_reward_ci']:.2f}   (paper Table 3: 1390.82)")
    print(f"  average steps   {summary['avg_steps']:9.2f} ± {summary['avg_steps_ci']:.2f}   (paper: 48.1)")
    print(f"  success rate    {100 * summary['success_rate']:8.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]   (paper: 100 %)")
    print(f"  steps on success {summary['avg_steps_success']:.2f} vs straight-line bound "
          f"{summary['avg_straight_line_steps_success']:.2f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        write_json(summary, args.json)
    if args.figure:
        fig_test_trajectories(rollout, leader_episode_stats(rollout, config), args.figure)
    return summary


if __name__ == "__main__":
    cli.run(main)
