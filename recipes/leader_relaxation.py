"""How many steps could any leader need at least, under a follower acceleration limit? A relaxation's estimate.

    python recipes/leader_relaxation.py --formation line --follower-accel 2 --episodes 1000 --seed 0 \\
        --json out.json --figure out.png
    python recipes/leader_relaxation.py --formation triangle --follower-accel 2 \\
        --checkpoint hhypidrl/assets/leader_triangle_a3.pt        # the a_f = 3 leader, planning for 2

For the leader shipped for ``--formation`` and ``--follower-accel`` (or ``--checkpoint``'s, planning for that
limit), the same test episodes twice: driven by the leader, and the steps each start needs in the line-of-sight
relaxation of :mod:`hhypidrl.leader_relaxation`, under two slot limits: ``physical`` (only what followers on their
slots need: velocity changes within ``a_f dt``, speeds within ``v_f,max``) and ``design`` (the limit the leader
drives under: ``kappa_accel``, ``kappa`` and the hold share). The relaxation drops the lateral offset and the walls,
so its continuous optimum is below every leader's steps; its estimate here is on a grid of moves, which can only make
it slower, so where the estimate is below a step target, the relaxation cannot prove that target out of reach.
Each relaxation takes minutes on a CPU at the default resolution; ``--speed-steps 2 --steer-steps 2 --heading-bins
180`` takes seconds, but its coarser moves cannot steer at speed and overstate the steps (docs/acceleration.md).
The leader runs on ``--device``; the relaxation on the CPU, in float64.
"""
from __future__ import annotations

import argparse
import math
import time

import torch

from hhypidrl import cli
from hhypidrl.agents.leader import accel_leader_env
from hhypidrl.checkpoints import CheckpointError
from hhypidrl.config import ConfigError, FormationConfig
from hhypidrl.formations import formation_offsets
from hhypidrl.geometry import wrap_angle
from hhypidrl.leader_eval import evaluate_leader, leader_episode_stats
from hhypidrl.leader_relaxation import design_limit, line_of_sight_progress, physical_limit, relaxed_steps
from hhypidrl.plotting.leader import fig_relaxed_steps
from hhypidrl.runs import write_json
from hhypidrl.stats import mean_ci


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    cli.add_accel_leader_flags(p, "a leader trained under some follower acceleration limit, planning for A_F "
                                  "(default: the one shipped for --formation and --follower-accel)")
    p.add_argument("--heading-bins", type=cli.int_in(8, 1440), default=360, help="heading bins over 2 pi (default 360)")
    p.add_argument("--max-steps", type=cli.int_in(1, 300), default=160, help="horizon of the relaxation (default 160)")
    p.add_argument("--device", type=cli.device_type, default="cuda" if torch.cuda.is_available() else "cpu",
                   help="where the leader's episodes run")
    p.add_argument("--json", type=cli.json_file, default=None, help="write the summary here")
    p.add_argument("--figure", type=cli.figure_file, default=None, help="write the per-episode figure here (PNG)")
    args = p.parse_args(argv)
    try:
        FormationConfig(name=args.formation)
    except ConfigError as e:
        p.error(f"--formation {args.formation}: {str(e).splitlines()[0]}")
    try:
        policy, config, path = accel_leader_env(args.formation, args.follower_accel, args.checkpoint, args.device)
    except CheckpointError as e:
        p.error(f"--checkpoint {e}" if args.checkpoint else str(e))
    limit = config.feasibility
    t0 = time.perf_counter()
    _, rollout = evaluate_leader(policy, episodes=args.episodes, seed=args.seed, config=config, device=args.device)
    rollout = rollout.to("cpu")
    stats = leader_episode_stats(rollout, config)
    leader_wall = time.perf_counter() - t0
    d = rollout["target"][:, 0] - rollout["pose"][:, 0, :2]
    psi0 = wrap_angle(rollout["pose"][:, 0, 2] - torch.atan2(d[:, 1], d[:, 0]))
    ok, steps = stats["success"], stats["steps"]
    offsets = formation_offsets(limit.formation)
    dt = config.world.dt
    limits = {"physical": physical_limit(args.follower_accel, limit.follower_max_speed, dt),
              "design": design_limit(limit, dt)}
    summary = {"checkpoint": str(path), "formation": args.formation, "follower_accel": args.follower_accel,
               "episodes": args.episodes, "seed": args.seed, "leader_wall_s": leader_wall,
               "leader_success_rate": float(ok.float().mean()), "leader_steps_success": float(steps[ok].mean()),
               "resolution": {"speed_steps": args.speed_steps, "steer_steps": args.steer_steps,
                              "heading_bins": args.heading_bins, "max_steps": args.max_steps, "grid": args.grid},
               "relaxations": {}}
    print(f"{args.episodes} episodes, seed {args.seed}: leader {path} {100 * summary['leader_success_rate']:.1f} % "
          f"success, {summary['leader_steps_success']:.2f} steps on success ({leader_wall:.0f} s)")
    relaxed = {}
    for name, slot_limit in limits.items():
        t0 = time.perf_counter()
        out = line_of_sight_progress(offsets, slot_limit, robot=config.robot, world=config.world,
                                     max_steps=args.max_steps, speed_steps=args.speed_steps,
                                     steer_steps=args.steer_steps, heading_bins=args.heading_bins, grid=args.grid)
        r = relaxed_steps(out["H"], psi0, stats["dist0"], config.robot.target_radius).float()
        relaxed[name] = r
        fin = torch.isfinite(r)
        gap, gap_ci = mean_ci((steps - r)[ok & fin]) if (ok & fin).any() else (math.nan, math.nan)
        row = {"limit": {"max_change": slot_limit.max_change, "hold_share": slot_limit.hold_share,
                         "max_slot_speed": slot_limit.max_slot_speed},
               "steps_mean": float(r[fin].mean()), "beyond_horizon": int((~fin).sum()),
               "steps_mean_on_leader_success": float(r[ok & fin].mean()),
               "leader_minus_relaxed_on_success": [gap, gap_ci],
               "leader_faster_share": float((steps[ok & fin] < r[ok & fin]).float().mean()),
               "grid": out["grid"], "feasible_moves": out["feasible_share"], "wall_s": time.perf_counter() - t0}
        summary["relaxations"][name] = row
        print(f"  relaxation, {name} limit (max change {slot_limit.max_change:.3g} m/s per step): "
              f"{row['steps_mean']:.2f} steps ({row['steps_mean_on_leader_success']:.2f} on the leader's successes, "
              f"leader − relaxation {gap:+.2f} ± {gap_ci:.2f}; leader faster in "
              f"{100 * row['leader_faster_share']:.1f} %; {row['beyond_horizon']} beyond {args.max_steps} steps; "
              f"{row['wall_s']:.0f} s)")
        if row["beyond_horizon"]:
            print(f"    {row['beyond_horizon']} starts need more than --max-steps {args.max_steps}: "
                  "the means leave them out")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        write_json(summary, args.json)
    if args.figure:
        fig_relaxed_steps(psi0, steps, ok, relaxed, args.figure,
                          title=f"{args.formation}, a_f = {args.follower_accel:g} m/s^2, {args.episodes} episodes")
    return summary


if __name__ == "__main__":
    cli.run(main)
