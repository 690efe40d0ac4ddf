"""A speed-limit leader under its followers' acceleration limit, untrained for it: success and steps per hold share.

    python benchmarks/leader_under_accel.py --leader triangle --formation triangle --follower-accel 3 \
        --hold-shares 0.3 0.4 0.5 0.6 0.7 0.8 --json docs/results/accel/leader_under_accel_triangle.json

The formation-aware leader shipped for ``--leader`` (``assets/leader_<F>.pt``, trained under the speed limit only) is
widened to the 15-input observation of the acceleration limit with zero weights on the new features
(:func:`hhypidrl.agents.leader.warm_start_actor`, what ``LeaderSACConfig.init_actor`` does), so it acts as it always
did, and ``limit_leader_accel`` makes each command feasible for ``--formation``'s slots at ``--follower-accel`` with
hold share ``η`` (``FeasibilityConfig.accel_hold_share``). Deterministic episodes from ``--seed`` (docs/acceleration.md).
"""
from __future__ import annotations

import argparse
import time

import torch

from hhypidrl import cli
from hhypidrl.agents.leader import formation_aware_leader_path, load_leader_env_config, warm_start_actor
from hhypidrl.config import FormationConfig, LeaderEnvConfig
from hhypidrl.leader_eval import evaluate_leader
from hhypidrl.observations import leader_obs_dim
from hhypidrl.runs import write_json


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--leader", default="triangle", help="formation whose speed-limit leader drives (assets/leader_<F>.pt)")
    p.add_argument("--formation", default=None, help="formation whose limits apply (default: --leader's)")
    p.add_argument("--follower-accel", type=cli.follower_accel_type, default=3.0, metavar="A_F")
    p.add_argument("--hold-shares", type=cli.float_in(0.0, 1.0, lo_open=True), nargs="+", default=[0.5])
    cli.add_episode_flags(p)
    p.add_argument("--json", type=cli.json_file, default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    source = formation_aware_leader_path(args.leader)
    trained = load_leader_env_config(source)
    formation = FormationConfig(name=args.formation or args.leader)
    widened = trained.feasibility.replace(formation=formation, follower_max_accel=args.follower_accel)
    policy = warm_start_actor(source, leader_obs_dim(widened)).to(args.device)
    rows = []
    for share in args.hold_shares:
        config = LeaderEnvConfig(world=trained.world, robot=trained.robot,
                                 feasibility=widened.replace(accel_hold_share=share))
        t0 = time.perf_counter()
        summary, _ = evaluate_leader(policy, episodes=args.episodes, seed=args.seed, config=config, device=args.device)
        rows.append({"hold_share": share, **summary, "wall_s": time.perf_counter() - t0})
        print(f"eta {share:g}: success {100 * summary['success_rate']:.1f} %, steps {summary['avg_steps']:.1f} "
              f"({rows[-1]['wall_s']:.0f} s)")
    out = {"leader": str(source.name), "formation": formation.name, "follower_accel": args.follower_accel,
           "episodes": args.episodes, "seed": args.seed, "rows": rows}
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        write_json(out, args.json)
    return out


if __name__ == "__main__":
    cli.run(main)
