"""The paper's hierarchy and the formation-aware one side by side, paired on the same test episodes (issue 12).

    python recipes/compare_hierarchies.py --episodes 200 --seed 0 --out docs/results/hierarchies
    python recipes/compare_hierarchies.py --disturbed-residual triangle:runs/d0/best.pt --disturbed-residual line:...

Per formation (triangle, line) and condition (``nominal``, ``disturbed``: docs/disturbances.md), on the same
episodes (same starts, targets and follower spawns: seeded resets):

- **paper hierarchy**: the shipped paper leader (no limit), FF + PD with the paper's backward-difference
  feed-forward, and HM-DRL with the shipped residual (``assets/followers_triangle.pt``, deployed on the line too);
- **formation-aware hierarchy**: the leader shipped for the formation (trained under its feasibility limit, the env
  applies it), FF + PD with the leader-intent feed-forward, and HM-DRL with the residual shipped for that leader
  (``assets/followers_<formation>_fa.pt``; in the ``disturbed`` condition the one trained under it,
  ``assets/followers_<formation>_fa_disturbed.pt``, or the one given by ``--disturbed-residual FORMATION:PATH``,
  e.g. another seed of ``sac_followers_per.py --disturbance disturbed``). The paper hierarchy keeps its nominal
  residual in both conditions (no disturbed one is shipped for it; docs/results/ablation.md trained some).

Paired per-episode differences with 95 % intervals: formation-aware − paper for each controller (AvgPosErr,
AvgDistErr, and the leader's mission time in steps over the episodes both leaders finished), and HM-DRL − FF + PD
within each hierarchy. Writes ``hierarchies.json`` and ``hierarchies.md`` to ``--out``.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from hhypidrl import cli
from hhypidrl.agents.followers import load_follower_policy, shipped_followers_path
from hhypidrl.agents.leader import leader_feasibility, make_leader_policy
from hhypidrl.config import ControlConfig, FormationConfig, FormationEnvConfig, disturbance_preset
from hhypidrl.follower_eval import evaluate_with_ff_pd, paired_difference
from hhypidrl.runs import write_json
from hhypidrl.stats import mean_ci

HIERARCHIES = ("paper", "formation-aware")
CONTROLLERS = ("ff+pd", "hm-drl")


def residual_arg(text: str) -> tuple[str, Path]:
    formation, sep, path = text.partition(":")
    if not sep or not formation or not path:
        raise argparse.ArgumentTypeError(f"expected FORMATION:PATH, got {text!r}")
    if not Path(path).exists():
        raise argparse.ArgumentTypeError(f"{path} does not exist")
    return formation, Path(path)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--formations", nargs="+", default=["triangle", "line"], choices=["triangle", "line"])
    p.add_argument("--conditions", nargs="+", default=["nominal", "disturbed"], choices=["nominal", "disturbed"])
    p.add_argument("--disturbed-residual", type=residual_arg, action="append", default=[],
                   metavar="FORMATION:PATH", help="formation-aware residual for the disturbed condition")
    p.add_argument("--episodes", type=cli.episodes_type, default=200)
    p.add_argument("--seed", type=cli.seed_type, default=0)
    p.add_argument("--threads", type=cli.threads_type, default=1)
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", type=Path, default=Path("runs/hierarchies"))
    return p.parse_args(argv)


def paired_steps(a: dict, b: dict) -> tuple[float, float, int]:
    """Mean and 95 % half-width of ``a - b`` in episode steps over the episodes both leaders reached, and their
    number."""
    ea, eb = a["per_episode"], b["per_episode"]
    both = [sa - sb for sa, sb, ra, rb in zip(ea["steps"], eb["steps"], ea["reached"], eb["reached"]) if ra and rb]
    return (*mean_ci(both), len(both)) if both else (float("nan"), float("nan"), 0)


def run_cell(formation: str, condition: str, hierarchy: str, residual: Path, args) -> dict:
    """FF + PD and HM-DRL of one hierarchy on one formation and condition."""
    kind = "shipped" if hierarchy == "paper" else "formation-aware"
    ff_source = "backward" if hierarchy == "paper" else "intent"
    leader = make_leader_policy(kind, device=args.device, formation=formation)
    policy = load_follower_policy(residual, device=args.device)
    base = FormationEnvConfig(formation=FormationConfig(name=formation),
                              feasibility=leader_feasibility(kind, formation=formation),
                              disturbance=disturbance_preset(condition))
    hm = base.replace(control=policy.residual_control(ControlConfig(ff_source=ff_source)))
    summary, ref, paired, _ = evaluate_with_ff_pd(hm, args.episodes, leader=leader, policy=policy, seed=args.seed,
                                                  device=args.device)
    cells = {"ff+pd": ref, "hm-drl": summary}
    for r in cells.values():
        ep = r["per_episode"]
        reached = [n for n, ok in zip(ep["steps"], ep["reached"]) if ok]
        r["leader_steps_reached"] = sum(reached) / len(reached) if reached else float("nan")
    cells["residual"], cells["ff_source"] = str(residual), hm.control.ff_source
    cells["hm-drl - ff+pd"] = {k: list(v) for k, v in paired.items()}
    return cells


def main(argv=None) -> dict:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    disturbed = dict(args.disturbed_residual)
    t0, results = time.perf_counter(), []
    for formation in args.formations:
        for condition in args.conditions:
            fa_residual = disturbed.get(formation) if condition == "disturbed" else None
            cell = {"formation": formation, "condition": condition,
                    "paper": run_cell(formation, condition, "paper", shipped_followers_path("triangle"), args),
                    "formation-aware": run_cell(formation, condition, "formation-aware",
                                                fa_residual or shipped_followers_path(formation, "formation-aware",
                                                                                      condition),
                                                args)}
            paired = {}
            for c in CONTROLLERS:
                a, b = cell["formation-aware"][c], cell["paper"][c]
                paired[f"{c}: formation-aware - paper"] = {
                    "avg_pos_err": list(paired_difference(a, b, "avg_pos_err")),
                    "avg_dist_err": list(paired_difference(a, b, "avg_dist_err")),
                    "steps_both_reached": list(paired_steps(a, b))}
            for h in HIERARCHIES:
                paired[f"{h}: hm-drl - ff+pd"] = cell[h].pop("hm-drl - ff+pd")
            cell["paired"] = paired
            for h in HIERARCHIES:
                for c in CONTROLLERS:
                    cell[h][c].pop("per_episode")
            results.append(cell)
    summary = {"episodes": args.episodes, "seed": args.seed, "cells": results, "wall_s": time.perf_counter() - t0}
    write_json(summary, args.out / "hierarchies.json")
    (args.out / "hierarchies.md").write_text(table(summary))
    print(table(summary))
    return summary


def table(s: dict) -> str:
    out = [f"{s['episodes']} test episodes from seed {s['seed']} per cell, paired on the same episodes; "
           f"AvgPosErr / AvgDistErr [m], success, leader mean steps (successful leader episodes). "
           f"Wall {s['wall_s']:.0f} s.\n",
           "| formation, condition | paper hierarchy: FF + PD | HM-DRL | formation-aware: FF + PD (intent) | HM-DRL | "
           "HM-DRL formation-aware − paper | leader steps formation-aware − paper |",
           "|---|---|---|---|---|---|---|"]
    fmt = lambda r: f"{r['avg_pos_err']:.3f} / {r['avg_dist_err']:.3f}, {100 * r['success_rate']:.1f} %"  # noqa: E731
    for c in s["cells"]:
        p, f, d = c["paper"], c["formation-aware"], c["paired"]
        hm = d["hm-drl: formation-aware - paper"]
        steps = hm["steps_both_reached"]
        out.append(f"| {c['formation']}, {c['condition']} | {fmt(p['ff+pd'])} | {fmt(p['hm-drl'])}, "
                   f"{p['hm-drl']['leader_steps_reached']:.1f} steps | {fmt(f['ff+pd'])} | {fmt(f['hm-drl'])}, "
                   f"{f['hm-drl']['leader_steps_reached']:.1f} steps | {hm['avg_pos_err'][0]:+.3f} ± {hm['avg_pos_err'][1]:.3f}"
                   f" / {hm['avg_dist_err'][0]:+.3f} ± {hm['avg_dist_err'][1]:.3f} | {steps[0]:+.1f} ± {steps[1]:.1f} "
                   f"({steps[2]} episodes) |")
    out.append("\nHM-DRL − FF + PD within each hierarchy (paired, AvgPosErr / AvgDistErr [m]):\n")
    for c in s["cells"]:
        parts = [f"{h} {c['paired'][f'{h}: hm-drl - ff+pd']['avg_pos_err'][0]:+.4f} ± "
                 f"{c['paired'][f'{h}: hm-drl - ff+pd']['avg_pos_err'][1]:.4f} / "
                 f"{c['paired'][f'{h}: hm-drl - ff+pd']['avg_dist_err'][0]:+.4f}" for h in HIERARCHIES]
        out.append(f"- {c['formation']}, {c['condition']}: " + "; ".join(parts))
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    cli.run(main)
