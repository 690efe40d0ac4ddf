"""HM-DRL over training seeds against FF + PD, paired on the same test episodes (issue 12, part 6).

    python recipes/seed_study.py --followers runs/a/best.pt runs/b/best.pt runs/c/best.pt --formation triangle \\
        --leader formation-aware --disturbance disturbed --episodes 200 --seed 0 --out docs/results/x

``--follower-accel A`` tests residuals trained for followers limited to ``A`` m/s^2 (issue 19): the followers are
limited, the leader is the one shipped for that limit, and FF + PD runs each residual's own feedback law (the
square-root law of ``recipes/sac_followers_per.py --follower-accel``). ``--leader-checkpoint F`` tests behind another
learned leader (one trained under another acceleration limit plans for ``--follower-accel``'s); ``--leader-table T``
behind the min-time leader of that table (``recipes/min_time_leader.py --table``) under the same limit, with
``--kappa-accel`` / ``--hold-share`` the margins it was solved for.

Each checkpoint (one per training seed) is tested on the same ``--episodes`` episodes from ``--seed`` with its own
residual settings (``a_scaling``, ``residual_hold``, ``ff_source``), beside FF + PD with the same feed-forward on
the same episodes. Writes ``seeds.json`` (every checkpoint's summary and paired differences, and the mean with a
95 % Student-t interval over the checkpoints) and ``seeds.md`` (a table) into ``--out``.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from hhypidrl import cli
from hhypidrl.agents.followers import load_follower_policy
from hhypidrl.agents.leader import LEADER_KINDS, leader_and_limit
from hhypidrl.agents.min_time_leader import MinTimeLeader
from hhypidrl.config import (DISTURBANCE_PRESETS, ConfigError, ControlConfig, FollowerConfig, FormationConfig,
                             FormationEnvConfig, disturbance_preset)
from hhypidrl.follower_eval import accel_mismatch, evaluate_with_ff_pd
from hhypidrl.runs import write_json
from hhypidrl.stats import mean_ci

METRICS = ("avg_pos_err", "avg_dist_err", "success_rate")


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--followers", type=cli.input_path, nargs="+", required=True,
                   help="one best.pt per training seed (each file once)")
    p.add_argument("--formation", default="triangle")
    p.add_argument("--leader", choices=LEADER_KINDS, default="formation-aware")
    p.add_argument("--leader-checkpoint", type=cli.input_path, default=None,
                   help="the leader's policy file instead of the one shipped for --leader; one trained under another "
                        "follower acceleration limit plans for --follower-accel's")
    p.add_argument("--leader-table", type=cli.input_path, default=None, metavar="PT",
                   help="the leader drives by this min-time table (recipes/min_time_leader.py --table) instead of its "
                        "policy, under --follower-accel's limit")
    cli.add_wall_shield_flags(p)
    cli.add_beam_plan_flags(p)
    cli.add_accel_margin_flags(p)
    p.add_argument("--disturbance", choices=sorted(DISTURBANCE_PRESETS), default="nominal")
    p.add_argument("--follower-accel", type=cli.follower_accel_type, default=None, metavar="A_F",
                   help=cli.FOLLOWER_ACCEL_HELP)
    p.add_argument("--episodes", type=cli.episodes_type, default=200)
    p.add_argument("--seed", type=cli.seed_type, default=0)
    p.add_argument("--threads", type=cli.threads_type, default=1)
    p.add_argument("--device", type=cli.device_type, default="cpu")
    cli.add_link_flags(p)
    p.add_argument("--out", type=cli.output_dir, required=True)
    args = p.parse_args(argv)
    if args.episodes < 2:
        p.error("--episodes must be >= 2 here: every checkpoint is paired with FF + PD (the 95 % interval of a "
                "paired difference over one episode is undefined)")
    try:
        cli.wall_shield(args, "--leader-table")
        cli.beam_plan(args, "--leader-table")
    except ConfigError as e:
        p.error(str(e))
    seen: dict[Path, Path] = {}
    for path in args.followers:
        real = path.resolve()
        if real in seen:
            same = "" if str(seen[real]) == str(path) else f" (as {seen[real]})"
            p.error(f"--followers gives {path} twice{same}: each checkpoint once (a repeated one would count as "
                    "another training seed)")
        seen[real] = path
    return args


def over_seeds(rows: list[dict]) -> dict:
    """Mean and 95 % t-interval over checkpoints of each metric and each paired difference."""
    agg = {}
    for key in METRICS:
        agg[key] = mean_ci([r["hm-drl"][key] for r in rows], dist="t")
        agg[f"ff_pd_{key}"] = mean_ci([r["ff+pd"][key] for r in rows], dist="t")
    for key in ("avg_pos_err", "avg_dist_err"):
        agg[f"paired_{key}"] = mean_ci([r["paired"][key][0] for r in rows], dist="t")
    return agg


def main(argv=None) -> dict:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    for path in args.followers:
        if not path.exists():
            raise SystemExit(f"error: --followers: {path} does not exist")
    accel = args.follower_accel
    leader, limit, note = leader_and_limit(args.leader, args.leader_checkpoint, args.formation, accel, args.device)
    if note:
        print(note)
    try:
        limit = cli.with_accel_margins(args, limit)
    except ConfigError as e:
        raise SystemExit(f"error: {e}")
    base = FormationEnvConfig(formation=FormationConfig(name=args.formation),
                              follower=FollowerConfig(max_accel=accel or 0.0), feasibility=limit,
                              disturbance=disturbance_preset(args.disturbance))
    walls, beam = cli.wall_shield(args), cli.beam_plan(args)
    if args.leader_table is not None:
        try:
            leader = MinTimeLeader.from_file(args.leader_table, limit, base.leader, base.world, walls=walls,
                                             beam=beam)
        except ValueError as e:
            raise SystemExit(f"error: --leader-table {e}")
    link = cli.link_fields(args, base.disturbance)
    t0, rows = time.perf_counter(), []
    for path in args.followers:
        policy = load_follower_policy(path, device=args.device)
        if why := accel_mismatch(policy.env_config, accel):
            raise SystemExit(f"error: {path} {why} (a residual only means what it was trained in)")
        cfg = base.replace(control=policy.residual_control(ControlConfig(**link)))
        if why := policy.mismatch(cfg):
            raise SystemExit(f"error: {path}: {why}")
        hm, ref, paired, _ = evaluate_with_ff_pd(cfg, args.episodes, leader=leader, policy=policy, seed=args.seed,
                                                 device=args.device)
        res = {"hm-drl": hm, "ff+pd": ref}
        paired = {k: list(v) for k, v in paired.items()}
        for r in res.values():
            r.pop("per_episode")
        trained = policy.env_config or {}
        rows.append({"checkpoint": str(path), "ff_source": cfg.control.ff_source,
                     "residual_hold": cfg.control.residual_hold, "trained_disturbance": trained.get("disturbance"),
                     **res, "paired": paired})
    summary = {"formation": args.formation, "leader": args.leader, "disturbance": args.disturbance,
               "leader_checkpoint": None if args.leader_checkpoint is None else str(args.leader_checkpoint),
               "leader_table": None if args.leader_table is None else str(args.leader_table),
               "leader_walls": None if walls is None else walls.to_dict(),
               "leader_beam": None if beam is None else beam.to_dict(),
               "kappa_accel": limit.kappa_accel, "accel_hold_share": limit.accel_hold_share,
               "follower_accel": accel, "episodes": args.episodes, "seed": args.seed,
               "rows": rows, "over_seeds": over_seeds(rows) if len(rows) > 1 else None,
               "wall_s": time.perf_counter() - t0}
    write_json(summary, args.out / "seeds.json")
    (args.out / "seeds.md").write_text(table(summary))
    print(table(summary))
    return summary


def table(s: dict) -> str:
    limit = "" if s.get("follower_accel") is None else f", a_f = {s['follower_accel']:g} m/s²"
    leader = s["leader"] + (f" ({s['leader_checkpoint']})" if s.get("leader_checkpoint") else "") + \
        (f", min-time table {s['leader_table']}" if s.get("leader_table") else "") + \
        (f", wall shield {s['leader_walls']['margin']:g} m" if s.get("leader_walls") else "")
    head = (f"HM-DRL vs FF + PD, {s['formation']}, leader {leader}, {s['disturbance']}{limit}, {s['episodes']} test "
            f"episodes from seed {s['seed']}\n\n"
            "| checkpoint | AvgPosErr [m] | AvgDistErr [m] | success | FF + PD AvgPosErr / AvgDistErr [m] | "
            "paired HM-DRL − FF + PD, AvgPosErr / AvgDistErr [m] |\n|---|---|---|---|---|---|\n")
    lines = []
    for r in s["rows"]:
        h, b, p = r["hm-drl"], r["ff+pd"], r["paired"]
        lines.append(f"| {r['checkpoint']} | {h['avg_pos_err']:.4f} | {h['avg_dist_err']:.4f} | "
                     f"{100 * h['success_rate']:.1f} % | {b['avg_pos_err']:.4f} / {b['avg_dist_err']:.4f} | "
                     f"{p['avg_pos_err'][0]:+.4f} ± {p['avg_pos_err'][1]:.4f} / "
                     f"{p['avg_dist_err'][0]:+.4f} ± {p['avg_dist_err'][1]:.4f} |")
    out = head + "\n".join(lines) + "\n"
    if (a := s["over_seeds"]) is not None:
        f = lambda k, d=4: f"{a[k][0]:.{d}f} ± {a[k][1]:.{d}f}"  # noqa: E731
        out += (f"\nOver the {len(s['rows'])} checkpoints (mean ± 95 % t-interval): AvgPosErr {f('avg_pos_err')} m, "
                f"AvgDistErr {f('avg_dist_err')} m, success {f('success_rate', 3)}; FF + PD {f('ff_pd_avg_pos_err')} / "
                f"{f('ff_pd_avg_dist_err')} m; HM-DRL − FF + PD {a['paired_avg_pos_err'][0]:+.4f} ± "
                f"{a['paired_avg_pos_err'][1]:.4f} m (AvgPosErr), {a['paired_avg_dist_err'][0]:+.4f} ± "
                f"{a['paired_avg_dist_err'][1]:.4f} m (AvgDistErr).\n")
    return out


if __name__ == "__main__":
    cli.run(main)
