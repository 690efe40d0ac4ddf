"""The no-learning baselines of the formation layer in one table (issue 3, SPEC §10).

    python recipes/formation_baselines.py --episodes 200 --seed 0 --out docs/results/formation_baselines

For every leader x formation x controller (FF+PD, PD, FF) it evaluates the controller with the
follower speed limit and without it (``max_speed = 1000``), and writes ``baselines.json`` and
``baselines.md`` (the markdown table docs/formation.md quotes) into ``--out``.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from hhypidrl import cli
from hhypidrl.agents.leader import LEADER_KINDS, leader_checkpoint_path, leader_feasibility, make_leader_policy
from hhypidrl.config import FollowerConfig, FormationConfig, FormationEnvConfig
from hhypidrl.envs import FormationEnv
from hhypidrl.follower_eval import controller_config, evaluate

FORMATIONS = FormationConfig.__dataclass_fields__["name"].metadata["choices"]
CONTROLLERS = ("ff+pd", "pd", "ff")   # no learning: hm-drl needs a residual (recipes/evaluate_followers.py runs it)


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=cli.episodes_type, default=200)
    p.add_argument("--seed", type=cli.seed_type, default=0)
    p.add_argument("--leaders", nargs="+", default=["shipped", "pursuit", "pursuit-slow"], choices=LEADER_KINDS,
                   help="formation-aware: the leader shipped for each formation, under the limit it was trained with")
    p.add_argument("--formations", nargs="+", default=["triangle", "line"], choices=FORMATIONS)
    p.add_argument("--controllers", nargs="+", default=list(CONTROLLERS), choices=CONTROLLERS,
                   help="the no-learning controllers (hm-drl and its residual: recipes/evaluate_followers.py)")
    p.add_argument("--threads", type=cli.threads_type, default=1)
    p.add_argument("--out", type=cli.output_dir, required=True)
    args = p.parse_args(argv)
    for leader_kind in args.leaders:             # a formation with no shipped leader: refused now, not after hours
        for formation in args.formations:
            leader_checkpoint_path(leader_kind, formation=formation)
    torch.set_num_threads(args.threads)
    rows, t_all = [], time.perf_counter()
    for leader_kind in args.leaders:
        for formation in args.formations:
            leader = make_leader_policy(leader_kind, formation=formation)
            feasibility = leader_feasibility(leader_kind, formation=formation)
            for controller in args.controllers:
                row = {"leader": leader_kind, "formation": formation, "controller": controller}
                for tag, vmax in (("", FollowerConfig().max_speed), ("_nolimit", 1000.0)):
                    cfg = FormationEnvConfig(formation=FormationConfig(name=formation),
                                             control=controller_config(controller),
                                             follower=FollowerConfig(max_speed=vmax), feasibility=feasibility)
                    t0 = time.perf_counter()
                    s, _ = evaluate(lambda b: FormationEnv(cfg, batch_size=[b], leader_policy=leader),
                                    args.episodes, seed=args.seed)
                    row.update({f"{k}{tag}": s[k] for k in ("avg_pos_err", "avg_pos_err_ci95", "avg_dist_err",
                                                             "success_rate", "success_rate_ci95_low",
                                                             "success_rate_ci95_high", "collided_rate", "steps")})
                    row[f"wall_s{tag}"] = time.perf_counter() - t0
                rows.append(row)
                print(f"{leader_kind:12s} {formation:8s} {controller:6s} AvgPosErr {row['avg_pos_err']:.3f} "
                      f"(no limit {row['avg_pos_err_nolimit']:.3f}) success {100 * row['success_rate']:.1f} %")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "baselines.json").write_text(json.dumps(rows, indent=2))
    lines = [f"{args.episodes} episodes per row, seed {args.seed}, total wall {time.perf_counter() - t_all:.0f} s "
             f"({args.threads} thread(s)).", "",
             "| leader | formation | controller | AvgPosErr [m] | AvgDistErr [m] | success [%] | collided [%] | "
             "AvgPosErr, no speed limit [m] | share of error from saturation |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        share = 1 - r["avg_pos_err_nolimit"] / r["avg_pos_err"]
        lines.append(f"| {r['leader']} | {r['formation']} | {r['controller'].upper()} | {r['avg_pos_err']:.3f} ± "
                     f"{r['avg_pos_err_ci95']:.3f} | {r['avg_dist_err']:.3f} | {100 * r['success_rate']:.1f} "
                     f"[{100 * r['success_rate_ci95_low']:.1f}, {100 * r['success_rate_ci95_high']:.1f}] | "
                     f"{100 * r['collided_rate']:.1f} | {r['avg_pos_err_nolimit']:.3f} | {100 * share:.0f} % |")
    (args.out / "baselines.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out / 'baselines.md'}")
    return rows


if __name__ == "__main__":
    cli.run(main)
