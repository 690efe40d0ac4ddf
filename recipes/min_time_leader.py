"""How fast can a leader reach its targets under a follower acceleration limit? One that drives by a minimum-time table.

    python recipes/min_time_leader.py --formation line --follower-accel 2 --episodes 1000 --seed 0 \\
        --table runs/min_time/line_a2.pt --json out.json --figure out.png
    python recipes/min_time_leader.py --formation triangle --follower-accel 2 \\
        --checkpoint hhypidrl/assets/leader_triangle_a3.pt        # the a_f = 3 leader, planning for 2
    python recipes/min_time_leader.py --formation line --follower-accel 2 --grid curvature --speed-steps 3 \\
        --escape                                                   # steering at speed, the edge escape on top

Solves the minimum-time table of :mod:`hhypidrl.min_time` (the whole problem but the walls, by value iteration on a
grid; tens of minutes on a CPU at the default resolution, kept in ``--table`` and reused when it was solved for the
same problem) under the limit the learned leader drives under, then drives the same test episodes twice: by
:class:`~hhypidrl.agents.min_time_leader.MinTimeLeader` (greedy in the table) and by the learned leader shipped for
``--formation`` and ``--follower-accel`` (or ``--checkpoint``'s, planning for that limit), both in the leader env
under its acceleration limit. Their steps are paired on the episodes both finish. The table's own estimate at each
start is reported beside them (an interpolated value: neither a bound nor a certificate).
"""
from __future__ import annotations

import argparse
import math
import time

import torch
from tqdm.auto import tqdm

from hhypidrl import cli
from hhypidrl.agents.escape import with_edge_escape
from hhypidrl.agents.leader import accel_leader_env
from hhypidrl.agents.min_time_leader import MinTimeLeader
from hhypidrl.checkpoints import CheckpointError
from hhypidrl.config import ESCAPE_TRIGGERS, ConfigError, EdgeEscapeConfig, FormationConfig
from hhypidrl.formations import formation_offsets
from hhypidrl.leader_eval import evaluate_leader, leader_episode_stats
from hhypidrl.leader_relaxation import move_grid
from hhypidrl.min_time import load_table, min_time_table, save_table, table_limit, table_meta
from hhypidrl.plotting.leader import fig_min_time_steps
from hhypidrl.runs import write_json
from hhypidrl.stats import mean_ci


def _episodes(policy, args, config) -> tuple[dict, dict, float]:
    t0 = time.perf_counter()
    summary, rollout = evaluate_leader(policy, episodes=args.episodes, seed=args.seed, config=config,
                                       device=args.device)
    rollout = rollout.to("cpu")
    stats = leader_episode_stats(rollout, config)
    d = rollout["target"][:, 0] - rollout["pose"][:, 0, :2]
    stats["bearing0"] = torch.atan2(d[:, 1], d[:, 0]) - rollout["pose"][:, 0, 2]
    return summary, stats, time.perf_counter() - t0


def _failures(stats: dict) -> dict:
    """The failed episodes by cause: out of the world, or out of time (``world.max_steps``)."""
    failed = ~stats["success"]
    return {"left_world": int((failed & stats["left_world"]).sum()),
            "timed_out": int((failed & ~stats["left_world"]).sum())}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    cli.add_accel_leader_flags(p, "the learned leader to pair with, trained under some follower acceleration "
                                  "limit, planning for A_F (default: the one shipped for --formation and "
                                  "--follower-accel)")
    p.add_argument("--bearing-bins", type=cli.int_in(8, 720), default=180, help="bearing bins over 2 pi (default 180)")
    p.add_argument("--dist-bins", type=cli.int_in(8, 1024), default=192,
                   help="distance bins, uniform in sqrt(D) (default 192)")
    p.add_argument("--max-iters", type=cli.int_in(1, 2000), default=300,
                   help="value iterations at most (default 300; it stops when no value changes by 1e-3 steps)")
    p.add_argument("--table", type=cli.output_file(".pt"), default=None,
                   help="keep the solved table here and reuse it when it was solved for the same problem")
    p.add_argument("--device", type=cli.device_type, default="cuda" if torch.cuda.is_available() else "cpu",
                   help="where the episodes run (the table is solved on the CPU)")
    cli.add_accel_margin_flags(p)
    p.add_argument("--escape", nargs="?", const="zone", default=None, choices=ESCAPE_TRIGGERS,
                   help="both leaders drive with the scripted edge escape on top and the limit's axis fallback "
                        "(hhypidrl.agents.escape: the table has no walls); its trigger: zone (the default) or predict")
    p.add_argument("--lookahead", type=int, choices=(1, 2), default=1,
                   help="moves the min-time leader looks ahead of the table: 1 (greedy in it) or 2 (the best second "
                        "move after each first one; K times the lookups)")
    cli.add_wall_shield_flags(p)
    cli.add_beam_plan_flags(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar for the value iteration")
    p.add_argument("--json", type=cli.json_file, default=None, help="write the summary here")
    p.add_argument("--figure", type=cli.figure_file, default=None, help="write the per-episode figure here (PNG)")
    args = p.parse_args(argv)
    try:
        beam = cli.beam_plan(args)
    except ConfigError as e:
        p.error(str(e))
    try:
        FormationConfig(name=args.formation)
    except ConfigError as e:
        p.error(f"--formation {args.formation}: {str(e).splitlines()[0]}")
    try:
        learned, config, path = accel_leader_env(args.formation, args.follower_accel, args.checkpoint, args.device)
    except CheckpointError as e:
        p.error(f"--checkpoint {e}" if args.checkpoint else str(e))
    try:
        config = config.replace(feasibility=cli.with_accel_margins(args, config.feasibility))
    except ConfigError as e:
        p.error(str(e))
    limit = config.feasibility
    offsets, slot_limit = formation_offsets(limit.formation).double(), table_limit(limit, config.world.dt)
    resolution = {"speed_steps": args.speed_steps, "steer_steps": args.steer_steps,
                  "bearing_bins": args.bearing_bins, "dist_bins": args.dist_bins, "max_dist": 30.0, "grid": args.grid}
    meta = table_meta(offsets, slot_limit, config.robot, config.world, **resolution)
    t0 = time.perf_counter()
    if args.table is not None and args.table.exists():
        grid = move_grid(offsets, slot_limit, config.robot, config.world.dt, args.speed_steps, args.steer_steps,
                         args.grid)
        try:
            table = load_table(args.table, meta, grid)
        except ValueError as e:
            p.error(f"--table {e}")
        print(f"table: {args.table} ({table.iterations} iterations, last change {table.residual:.2g} steps)")
    else:
        bar = tqdm(total=args.max_iters, unit="sweep", desc="value iteration", disable=args.no_progress)
        table = min_time_table(offsets, slot_limit, robot=config.robot, world=config.world,
                               speed_steps=args.speed_steps, steer_steps=args.steer_steps,
                               bearing_bins=args.bearing_bins, dist_bins=args.dist_bins,
                               max_dist=resolution["max_dist"], max_iters=args.max_iters, grid=args.grid,
                               progress=lambda i, change: (bar.update(1), bar.set_postfix(change=f"{change:.3g}")))
        bar.close()
        if args.table is not None:
            args.table.parent.mkdir(parents=True, exist_ok=True)
            save_table(table, args.table, meta)
    table_wall = time.perf_counter() - t0
    if table.residual > 1e-3:
        print(f"  the value iteration stopped at --max-iters {args.max_iters} with a change of {table.residual:.3g} "
              "steps: the table has not converged")
    print(f"table: {table.value.shape[0]} reachable states x {args.bearing_bins} bearings x {args.dist_bins} "
          f"distances, {table.iterations} iterations ({table_wall:.0f} s)")
    walls = cli.wall_shield(args)
    planner = MinTimeLeader(table, robot=config.robot, world=config.world, lookahead=args.lookahead, walls=walls,
                            beam=beam)
    if args.escape:
        escape = EdgeEscapeConfig(trigger=args.escape)
        planner, feasibility = with_edge_escape(planner, config.world, config.robot, limit, escape)
        learned, _ = with_edge_escape(learned, config.world, config.robot, limit, escape)
        config = config.replace(feasibility=feasibility)
    mt_summary, mt, mt_wall = _episodes(planner, args, config)
    plans = None
    if beam is not None:                     # paired against the same leader without plans (no escape with --beam)
        own_summary, own, own_wall = _episodes(MinTimeLeader(table, robot=config.robot, world=config.world,
                                                             lookahead=args.lookahead, walls=walls), args, config)
        pair = mt["success"] & own["success"]
        diff = (mt["steps"] - own["steps"])[pair]
        d, d_ci = mean_ci(diff) if pair.any() else (math.nan, math.nan)
        plans = {"made": planner.plans_made, "driven": planner.plans_used,
                 "without_plans": {"success_rate": own_summary["success_rate"], "avg_steps": own_summary["avg_steps"],
                                   "wall_s": own_wall},
                 "paired_on_both_successes": {"episodes": int(pair.sum()), "planned_minus_own": [d, d_ci],
                                              "faster": int((diff < 0).sum()), "slower": int((diff > 0).sum()),
                                              "success_only_planned": int((mt["success"] & ~own["success"]).sum()),
                                              "success_only_own": int((own["success"] & ~mt["success"]).sum())}}
        print(f"  planned: {planner.plans_used} of {planner.plans_made} plans driven; without plans "
              f"{100 * own_summary['success_rate']:.1f} % / {own_summary['avg_steps']:.2f} steps; planned - own "
              f"{d:+.2f} ± {d_ci:.2f} steps on {int(pair.sum())} episodes ({int((diff < 0).sum())} faster, "
              f"{int((diff > 0).sum())} slower)")
    le_summary, le, le_wall = _episodes(learned, args, config)
    rest = table.row_of[table.grid.rest]
    estimate = table.lookup(rest, le["dist0"].float(), le["bearing0"].float())
    both = mt["success"] & le["success"]
    mt_failed, le_failed = _failures(mt), _failures(le)
    gap, gap_ci = mean_ci((mt["steps"] - le["steps"])[both]) if both.any() else (math.nan, math.nan)
    summary = {"checkpoint": str(path), "formation": args.formation, "follower_accel": args.follower_accel,
               "episodes": args.episodes, "seed": args.seed, "resolution": resolution, "lookahead": args.lookahead,
               "escape": args.escape, "walls": None if walls is None else walls.to_dict(),
               "beam": None if beam is None else {**beam.to_dict(), "plans": plans},
               "kappa_accel": limit.kappa_accel, "hold_share": limit.accel_hold_share,
               "table": {"iterations": table.iterations, "last_change": table.residual, "wall_s": table_wall,
                         "reachable_states": int(table.value.shape[0]), "file": None if args.table is None
                         else str(args.table), "estimate_mean": float(estimate.mean())},
               "min_time_leader": {**mt_summary, "wall_s": mt_wall, "failures": mt_failed},
               "learned_leader": {**le_summary, "wall_s": le_wall, "failures": le_failed},
               "paired_on_both_successes": {"episodes": int(both.sum()), "min_time_minus_learned": [gap, gap_ci],
                                            "min_time_faster_share":
                                                float((mt["steps"] < le["steps"])[both].float().mean())}}
    for name, s, f in (("min-time leader", mt_summary, mt_failed), ("learned leader", le_summary, le_failed)):
        print(f"  {name:16s} {100 * s['success_rate']:5.1f} % success, {s['avg_steps']:.2f} steps "
              f"({s['avg_steps_success']:.2f} on success); failed: {f['left_world']} out of the world, "
              f"{f['timed_out']} out of time")
    print(f"  paired on the {int(both.sum())} episodes both finish: min-time - learned {gap:+.2f} ± {gap_ci:.2f} "
          f"steps; the table's estimate at the starts {float(estimate.mean()):.2f} steps")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        write_json(summary, args.json)
    if args.figure:
        fig_min_time_steps(le["bearing0"], le["steps"], le["success"], mt["steps"], mt["success"], estimate,
                           args.figure, title=f"{args.formation}, a_f = {args.follower_accel:g} m/s^2, "
                                                f"{args.episodes} episodes")
    return summary


if __name__ == "__main__":
    cli.run(main)
