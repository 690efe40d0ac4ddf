"""How many of a min-time leader's steps do the walls cost? Its own policy rolled on its grid, with and without walls.

    python benchmarks/grid_free_space.py --formation line --follower-accel 2 --kappa-accel 1 --hold-share 1 \\
        --leader-table runs/min_time/line_a2_k1_h1_uniform_b360.pt --episodes 1000 --seed 0 --json out.json

Drives the min-time leader of ``--leader-table`` (greedy in the table, no shield) on the deterministic episodes from
``--seed`` in the leader env, then rolls the same policy from the same starts on its move grid
(:meth:`~hhypidrl.agents.min_time_leader.MinTimeLeader.policy_steps`): once in the world, where the grid's steps
should be the env's, and once with the walls moved 5 km out (starts and targets shifted with them). On the episodes
the env leader loses it reports their steps without walls, beside the steps that a mean of ``--step-target`` over
all episodes leaves them, given what the others take.
"""
from __future__ import annotations

import argparse
import time

import torch

from hhypidrl import cli
from hhypidrl.agents.leader import formation_aware_leader_path, load_leader_env_config
from hhypidrl.agents.min_time_leader import MinTimeLeader
from hhypidrl.config import ConfigError, WorldConfig
from hhypidrl.leader_eval import leader_episode_stats, leader_rollout
from hhypidrl.runs import write_json

FAR = 5000.0     # [m]: the walls this far out of reach


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--formation", default="line")
    p.add_argument("--follower-accel", type=cli.follower_accel_type, default=2.0, metavar="A_F")
    p.add_argument("--leader-table", type=cli.input_path, required=True,
                   help="the min-time table (recipes/min_time_leader.py --table), in the env of the leader shipped "
                        "for --formation and --follower-accel")
    cli.add_accel_margin_flags(p)
    p.add_argument("--step-target", type=cli.float_in(1.0, 1000.0), default=80.0,
                   help="the mean steps the budget of the lost episodes is worked out for (default 80)")
    cli.add_episode_flags(p)
    p.add_argument("--json", type=cli.json_file, default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    config = load_leader_env_config(formation_aware_leader_path(args.formation, args.follower_accel))
    try:
        config = config.replace(feasibility=cli.with_accel_margins(args, config.feasibility))
        leader = MinTimeLeader.from_file(args.leader_table, config.feasibility, config.robot, config.world)
    except ConfigError as e:
        p.error(str(e))
    except ValueError as e:
        p.error(f"--leader-table {e}")
    t0 = time.perf_counter()
    rollout = leader_rollout(leader, episodes=args.episodes, seed=args.seed, config=config, device=args.device)
    stats = leader_episode_stats(rollout, config)
    start, target = rollout["pose"][:, 0].cpu().double(), rollout["target"][:, 0].cpu().double()
    rest = torch.full((args.episodes,), int(leader.table.grid.rest))
    w = config.world
    in_world = leader.policy_steps(rest, start[:, 0], start[:, 1], start[:, 2], target, w.max_steps)
    free = MinTimeLeader(leader.table, robot=config.robot,
                         world=WorldConfig(width=w.width + 2 * FAR, height=w.height + 2 * FAR, dt=w.dt,
                                           max_steps=w.max_steps))
    no_walls = free.policy_steps(rest, start[:, 0] + FAR, start[:, 1] + FAR, start[:, 2], target + FAR, w.max_steps)
    ok = stats["success"].cpu()
    env_steps = stats["steps"].cpu().long()
    budget = args.step_target * args.episodes - float(env_steps[ok].sum())
    lost = (~ok).nonzero().view(-1)
    summary = {"leader_table": str(args.leader_table), "formation": args.formation,
               "follower_accel": args.follower_accel, "kappa_accel": config.feasibility.kappa_accel,
               "hold_share": config.feasibility.accel_hold_share, "episodes": args.episodes, "seed": args.seed,
               "env": {"success_rate": float(ok.float().mean()), "steps_on_success": int(env_steps[ok].sum())},
               "grid_equals_env_on_successes": int((in_world[ok] == env_steps[ok]).sum()),
               "lost": {"episodes": int(lost.numel()), "steps_without_walls": int(no_walls[lost].sum()),
                        "all_reach_without_walls": bool((no_walls[lost] > 0).all()),
                        "budget_for_mean_target": budget, "step_target": args.step_target},
               "mean_without_walls": float(no_walls.double().mean()) if bool((no_walls > 0).all()) else None,
               "wall_s": time.perf_counter() - t0}
    print(f"env: {100 * summary['env']['success_rate']:.1f} % success; the grid rollout takes the env's steps on "
          f"{summary['grid_equals_env_on_successes']} of {int(ok.sum())} successful episodes")
    print(f"the {lost.numel()} lost episodes take {summary['lost']['steps_without_walls']} steps without walls; a mean "
          f"of {args.step_target:g} over all {args.episodes} leaves them {budget:.0f}; mean without walls "
          f"{summary['mean_without_walls']}")
    if args.json:
        write_json(summary, args.json)
    return summary


if __name__ == "__main__":
    cli.run(main)
