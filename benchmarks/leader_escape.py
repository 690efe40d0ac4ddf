"""Are the episodes a leader loses under its followers' acceleration limit reachable at all? A scripted escape.

    python benchmarks/leader_escape.py --formation triangle --follower-accel 3 --episodes 1000 \
        --json docs/results/accel/leader_escape_triangle.json
    python benchmarks/leader_escape.py --formation line --follower-accel 2 --kappa-accel 1 --hold-share 1 \
        --leader-table runs/min_time/line_a2_k1_h1_uniform_b360.pt --episodes 1000 --json out.json

Runs the leader shipped for ``--formation`` and ``--follower-accel`` (or ``--checkpoint``, or the min-time leader of
``--leader-table`` in that leader's env, with ``--kappa-accel`` / ``--hold-share`` as the table was solved for) on
deterministic episodes from ``--seed`` and lists the ones it fails, each with its cause (out of the world or out of
time). Then, from the same starts, the same env (its speed and acceleration
limits applied to every command) drives a scripted turn in place: ``--hold-steps`` steps at speed 0 with the
steering going to full lock (no slot's velocity changes while ``v = 0``), then a gentle acceleration command with
the lock kept, turning left and, separately, right. It reports for each failed start whether the leader stays in
the world on each side over ``--steps`` steps and how far it turned. A start saved this way shows that the leader's
failure there is the policy's, not the limit's (docs/acceleration.md). With ``--leader-table`` and ``--walls``, the
min-time leader drives the same episodes again with its wall shield (:mod:`hhypidrl.wall_shield`), and each failure
gets what the shielded leader made of it; ``--figure`` draws the failed episodes' paths both ways.
"""
from __future__ import annotations

import argparse
import time

import torch

from hhypidrl import cli
from hhypidrl.agents.leader import formation_aware_leader_path, load_leader_env_config, load_leader_policy
from hhypidrl.agents.min_time_leader import MinTimeLeader
from hhypidrl.config import ConfigError
from hhypidrl.envs.factory import make_leader_env
from hhypidrl.geometry import outside_world
from hhypidrl.leader_eval import leader_episode_stats, leader_rollout
from hhypidrl.plotting.leader import fig_shielded_paths
from hhypidrl.runs import write_json


def scripted_turn(config, episodes: int, seed: int, steer: float, *, hold_steps: int, accel: float, steps: int,
                  device=None) -> dict[str, torch.Tensor]:
    """Per world of ``episodes`` (the same starts as :func:`leader_rollout` from ``seed``): whether the leader stays
    inside the world for ``steps`` steps of the scripted turn to side ``steer`` (+1 left, -1 right), and the heading
    it turned [rad] and its last speed."""
    env = make_leader_env(config, num_envs=episodes, device=device, seed=seed)
    td = env.reset()
    w, h = config.world.width, config.world.height
    inside = torch.ones(episodes, dtype=torch.bool, device=td.device)
    turned = torch.zeros(episodes, device=td.device)
    for t in range(steps):
        action = torch.tensor([-1.0 if t < hold_steps else accel, steer], device=td.device).expand(episodes, 2)
        td.set("action", action.clone())
        nxt = env.step(td)["next"]
        inside &= ~outside_world(nxt["pose"][:, 0], nxt["pose"][:, 1], w, h)
        turned += torch.remainder(nxt["pose"][:, 2] - td["pose"][:, 2] + torch.pi, 2 * torch.pi) - torch.pi
        td = nxt.clone()
    return {"inside": inside, "turned": turned.abs(), "speed": td["speed"][:, 0]}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--formation", default="triangle", help="the shipped leader's formation (default: triangle)")
    p.add_argument("--follower-accel", type=cli.follower_accel_type, default=3.0, metavar="A_F")
    p.add_argument("--checkpoint", type=cli.input_path, default=None, help="a leader file (default: the shipped one)")
    p.add_argument("--leader-table", type=cli.input_path, default=None,
                   help="drive the min-time leader of this table (recipes/min_time_leader.py --table) instead, in the "
                        "env of the leader above")
    cli.add_accel_margin_flags(p)
    cli.add_wall_shield_flags(p)
    p.add_argument("--figure", type=cli.figure_file, default=None,
                   help="with --walls: the failed episodes' paths without and with the shield (PNG)")
    p.add_argument("--hold-steps", type=cli.int_in(0, 1000), default=5, help="steps at speed 0 while steering")
    p.add_argument("--accel", type=cli.float_in(0.0, 1.0, lo_open=True), default=0.1,
                   help="the acceleration command after them (fraction of a_max)")
    p.add_argument("--steps", type=cli.int_in(1, 10000), default=150, help="steps of the scripted turn")
    cli.add_episode_flags(p)
    p.add_argument("--json", type=cli.json_file, default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    path = args.checkpoint or formation_aware_leader_path(args.formation, args.follower_accel)
    config = load_leader_env_config(path)
    try:
        config = config.replace(feasibility=cli.with_accel_margins(args, config.feasibility))
    except ConfigError as e:
        p.error(str(e))
    try:
        walls = cli.wall_shield(args, "--leader-table")
    except ConfigError as e:
        p.error(str(e))
    if args.figure is not None and walls is None:
        p.error("--figure draws the failed episodes with and without the wall shield: give --walls")
    if args.leader_table is not None:
        try:
            leader = MinTimeLeader.from_file(args.leader_table, config.feasibility, config.robot, config.world)
            shielded = None if walls is None else MinTimeLeader(leader.table, robot=config.robot,
                                                                world=config.world, walls=walls)
        except ValueError as e:
            p.error(f"--leader-table {e}")
    else:
        leader = load_leader_policy(path, device=args.device)
    t0 = time.perf_counter()
    rollout = leader_rollout(leader, episodes=args.episodes, seed=args.seed, config=config, device=args.device)
    stats = leader_episode_stats(rollout, config)
    failed = torch.nonzero(~stats["success"]).flatten()
    if walls is not None:
        rollout_s = leader_rollout(shielded, episodes=args.episodes, seed=args.seed, config=config, device=args.device)
        stats_s = leader_episode_stats(rollout_s, config)
    sides = {name: scripted_turn(config, args.episodes, args.seed, steer, hold_steps=args.hold_steps,
                                 accel=args.accel, steps=args.steps, device=args.device)
             for name, steer in (("left", 1.0), ("right", -1.0))}
    rows = []
    for i in failed.tolist():
        start, target = rollout["pose"][i, 0].tolist(), rollout["target"][i, 0].tolist()
        row = {"episode": i, "steps": int(stats["steps"][i]),
               "cause": "left_world" if stats["left_world"][i] else "timed_out", "start": [round(v, 3) for v in start],
               "target": [round(v, 3) for v in target]}
        for name, res in sides.items():
            row[name] = {"inside": bool(res["inside"][i]),
                         "turned_deg": round(float(res["turned"][i]) * 180 / torch.pi, 1),
                         "speed": round(float(res["speed"][i]), 3)}
        if walls is not None:
            row["shielded"] = {"success": bool(stats_s["success"][i]), "steps": int(stats_s["steps"][i]),
                               "cause": None if stats_s["success"][i] else
                               "left_world" if stats_s["left_world"][i] else "timed_out"}
        rows.append(row)
        print(f"episode {i:4d}: {row['cause']} after {row['steps']:3d} steps from {row['start']} | scripted turn left: "
              f"{'inside' if row['left']['inside'] else 'LEAVES'} ({row['left']['turned_deg']:.0f} deg), right: "
              f"{'inside' if row['right']['inside'] else 'LEAVES'} ({row['right']['turned_deg']:.0f} deg)" +
              ("" if walls is None else f" | shielded: {row['shielded']['cause'] or 'reached'} after "
                                        f"{row['shielded']['steps']} steps"))
    saved = sum(r["left"]["inside"] or r["right"]["inside"] for r in rows)
    print(f"{len(rows)} of {args.episodes} episodes failed; the scripted turn keeps {saved} of them inside the world "
          f"({time.perf_counter() - t0:.0f} s)")
    shield = None
    if walls is not None:
        rescued = [r["shielded"]["steps"] for r in rows if r["shielded"]["success"]]
        both = stats["success"] & stats_s["success"]
        extra = (stats_s["steps"] - stats["steps"])[both]
        shield = {"walls": walls.to_dict(), "success_rate": float(stats_s["success"].float().mean()),
                  "avg_steps": float(stats_s["steps"].float().mean()), "rescued": len(rescued),
                  "rescued_avg_steps": sum(rescued) / len(rescued) if rescued else None,
                  "paired_on_both_successes": {"episodes": int(both.sum()), "slower": int((extra > 0).sum()),
                                               "faster": int((extra < 0).sum()),
                                               "extra_steps": int(extra.sum())}}
        print(f"with the wall shield: {100 * shield['success_rate']:.1f} % success, {shield['avg_steps']:.2f} steps; "
              f"{len(rescued)} of the {len(rows)} failures reach the target; on the {int(both.sum())} episodes both "
              f"finish it is slower on {int((extra > 0).sum())}, faster on {int((extra < 0).sum())}, "
              f"{int(extra.sum()):+d} steps in all")
    if args.figure is not None:
        def paths(r, st):
            """Each failed episode's poses, the last (after its final step) included."""
            n = st["steps"].clamp_min(1).long().tolist()
            return [{"pose": torch.cat((r["pose"][i, :n[i]], r["next", "pose"][i, n[i] - 1:n[i]])).tolist(),
                     "target": r["target"][i, 0].tolist(), "success": bool(st["success"][i])} for i in failed.tolist()]
        fig_shielded_paths(paths(rollout, stats), paths(rollout_s, stats_s), args.figure,
                           (config.world.width, config.world.height),
                           f"{config.feasibility.formation.name}, the min-time leader's {len(rows)} failed episodes "
                           f"of {args.episodes}")
    out = {"leader": str(args.leader_table or path), "formation": config.feasibility.formation.name,
           "follower_accel": args.follower_accel, "kappa_accel": config.feasibility.kappa_accel,
           "hold_share": config.feasibility.accel_hold_share,
           "episodes": args.episodes, "seed": args.seed, "hold_steps": args.hold_steps, "accel": args.accel,
           "steps": args.steps, "success_rate": float(stats["success"].float().mean()), "failed": rows,
           "saved_by_scripted_turn": saved, "shield": shield, "wall_s": time.perf_counter() - t0}
    if args.json:
        write_json(out, args.json)                                  # makes the folder
    return out


if __name__ == "__main__":
    cli.run(main)
