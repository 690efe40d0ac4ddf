"""What the follower law's feedback gains are worth: the paper's PD against deadbeat P, per hierarchy (docs/gains.md).

    python recipes/gains_study.py --out docs/results/gains

1. **The grid, on validation episodes** (``--grid-seed``, default 1000: not the test episodes): FF + feedback for
   every ``K_p`` of ``--kp`` and ``K_d`` of ``--kd`` behind the formation-aware leaders, nominal, and under
   ``disturbed`` on the link stack (``kalman`` over the leader's plan, disturbance observer): which gains are best,
   chosen where nothing is reported.
2. **The test** (``--episodes`` from ``--seed``, default 200 from 0), per formation and cell (hierarchy, condition:
   the cells of ``recipes/compare_hierarchies.py``): FF + PD on the paper's gains, FF + P on deadbeat gains
   (``K_p = 1/dt, K_d = 0``, ``hhypidrl.control.deadbeat_gains``) and the residual shipped for the cell (HM-DRL, on
   the paper's gains it was trained on), paired on the same episodes; in the nominal formation-aware cell also the
   certified floor of any controller limited to ``v_f,max`` on those episodes (``hhypidrl.tracking_floor``).

Writes ``gains.json``, ``gains.md``, ``gains_grid.png`` (AvgPosErr over the grid) and ``gains_test.png`` (the three
controllers per cell) to ``--out``.
"""
from __future__ import annotations

import argparse
import time

import torch
from tqdm import tqdm

from hhypidrl import cli
from hhypidrl.agents.leader import make_leader_policy
from hhypidrl.control import gain_fields
from hhypidrl.follower_eval import controller_config, evaluate_config, paired_difference
from hhypidrl.hierarchies import ACCEL_HIERARCHY, LINK_HIERARCHY, stack
from hhypidrl.runs import write_json
from hhypidrl.stats import mean_ci
from hhypidrl.tracking_floor import error_sum_bounds, floor_config, floor_episodes, per_episode_mean

FORMATIONS = ("triangle", "line")
#: (hierarchy, condition, follower acceleration limit): the test cells
CELLS = (("paper", "nominal", None), ("formation-aware", "nominal", None), ("formation-aware", "disturbed", None),
         ("formation-aware", "harsh", None), (LINK_HIERARCHY, "nominal", None), (LINK_HIERARCHY, "disturbed", None),
         (LINK_HIERARCHY, "harsh", None), (ACCEL_HIERARCHY, "a_f=3", 3.0))
#: the grid's two settings: (hierarchy, condition)
GRID = (("formation-aware", "nominal"), (LINK_HIERARCHY, "disturbed"))
CELL_NAMES = tuple(f"{h}:{c}" for h, c, _ in CELLS)
CONTROLLERS = ("paper PD", "deadbeat P", "hm-drl")


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--formations", nargs="+", choices=FORMATIONS, default=list(FORMATIONS))
    p.add_argument("--cells", nargs="+", choices=CELL_NAMES, default=list(CELL_NAMES), metavar="HIERARCHY:CONDITION",
                   help=f"the test cells (default all: {', '.join(CELL_NAMES)})")
    p.add_argument("--kp", type=cli.float_in(0.0, 19.0, lo_open=True), nargs="+",
                   default=[2.5, 5.0, 7.5, 10.0, 12.5, 15.0],
                   help="the grid's proportional gains [1/s] (below 2/dt = 20, where P alone is unstable)")
    p.add_argument("--kd", type=cli.float_in(0.0, 10.0), nargs="+", default=[0.0, 0.5, 1.5])
    p.add_argument("--grid-seed", type=cli.seed_type, default=1000)
    cli.add_episode_flags(p)
    p.add_argument("--floor-iters", type=cli.int_in(1, 100000), default=4000)
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--out", type=cli.output_dir, required=True)
    args = p.parse_args(argv)
    if args.grid_seed == args.seed:
        p.error(f"--grid-seed {args.grid_seed} is --seed: the gains would be chosen on the test episodes")
    return args


def _with_gains(cfg, kp: float, kd: float):
    """FF + feedback of ``cfg`` (no residual) on gains ``K_p = kp, K_d = kd``."""
    return cfg.replace(control=controller_config("ff+pd", cfg.control).replace(kp=kp, kd=kd))


def _brief(s: dict) -> dict:
    return {k: v for k, v in s.items() if k != "per_episode"}


def grid(args, bar) -> list[dict]:
    rows = []
    for formation in args.formations:
        for hierarchy, condition in GRID:
            leader, hm, _, _ = stack(formation, hierarchy, condition, None, None, args.device)
            for kp in args.kp:
                for kd in args.kd:
                    s = evaluate_config(_with_gains(hm, kp, kd), args.episodes, leader=leader, seed=args.grid_seed,
                                        device=args.device)
                    rows.append({"formation": formation, "hierarchy": hierarchy, "condition": condition, "kp": kp,
                                 "kd": kd, **{k: s[k] for k in ("avg_pos_err", "avg_pos_err_ci95", "avg_dist_err",
                                                                "success_rate")}})
                    bar.update()
    return rows


def floor(formation: str, args, feasibility) -> list[float]:
    """Per-episode certified floor (lower bound) behind the formation-aware leader on the test episodes (a float64
    solve on the CPU, whatever ``--device``)."""
    leader = make_leader_policy("formation-aware", device="cpu", formation=formation)
    ep = floor_episodes(floor_config(formation, feasibility, ff_source="intent"), args.episodes, args.seed, leader)
    return per_episode_mean(error_sum_bounds(ep, iters=args.floor_iters)["lower"], ep["valid"]).tolist()


def measure_cell(formation: str, hierarchy: str, condition: str, a_f, args) -> dict:
    leader, hm, policy, residual = stack(formation, hierarchy, condition, a_f, a_f, args.device)
    dt = hm.world.dt
    run = dict(leader=leader, seed=args.seed, device=args.device)
    runs = {"paper PD": evaluate_config(_with_gains(hm, **gain_fields("paper", dt)), args.episodes, **run),
            "deadbeat P": evaluate_config(_with_gains(hm, **gain_fields("deadbeat", dt)), args.episodes, **run),
            "hm-drl": evaluate_config(hm, args.episodes, policy=policy, **run)}
    cell = {"formation": formation, "hierarchy": hierarchy, "condition": condition, "follower_accel": a_f,
            "residual": str(residual), "feedback": hm.control.feedback, "residual_gains": [hm.control.kp, hm.control.kd],
            **{c: _brief(r) for c, r in runs.items()}}
    cell["paired"] = {f"deadbeat P - {c}": {k: list(paired_difference(runs["deadbeat P"], runs[c], k))
                                            for k in ("avg_pos_err", "avg_dist_err")} for c in ("paper PD", "hm-drl")}
    if hierarchy == "formation-aware" and condition == "nominal":
        lower = floor(formation, args, hm.feasibility)
        law = runs["deadbeat P"]["per_episode"]["avg_pos_err"]
        cell["floor"] = {"lower": sum(lower) / len(lower), "iters": args.floor_iters,
                         "deadbeat P above the floor": list(mean_ci([x - y for x, y in zip(law, lower)]))}
    return cell


def main(argv=None) -> dict:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    n_grid = len(args.formations) * len(GRID) * len(args.kp) * len(args.kd)
    with tqdm(total=n_grid + len(args.formations) * len(args.cells), disable=args.no_progress, desc="gains") as bar:
        rows = grid(args, bar)
        grid_s = time.perf_counter() - t0
        cells = []
        for formation in args.formations:
            for hierarchy, condition, a_f in (c for c in CELLS if f"{c[0]}:{c[1]}" in args.cells):
                cells.append(measure_cell(formation, hierarchy, condition, a_f, args))
                bar.update()
    summary = {"episodes": args.episodes, "seed": args.seed, "grid_seed": args.grid_seed, "grid": rows,
               "best_on_grid": best(rows), "cells": cells, "grid_wall_s": grid_s,
               "wall_s": time.perf_counter() - t0}
    from hhypidrl.plotting.gains import fig_gain_grid, fig_gain_test
    summary["figures"] = [str(fig_gain_grid(rows, args.out / "gains_grid.png")),
                          str(fig_gain_test(cells, args.out / "gains_test.png", CONTROLLERS))]
    write_json(summary, args.out / "gains.json")
    (args.out / "gains.md").write_text(table(summary))
    print(table(summary))
    return summary


def best(rows: list[dict]) -> list[dict]:
    """The grid's lowest-AvgPosErr gains per formation and setting."""
    out = []
    for key in sorted({(r["formation"], r["hierarchy"], r["condition"]) for r in rows}):
        r = min((r for r in rows if (r["formation"], r["hierarchy"], r["condition"]) == key),
                key=lambda r: r["avg_pos_err"])
        out.append({k: r[k] for k in ("formation", "hierarchy", "condition", "kp", "kd", "avg_pos_err")})
    return out


def table(s: dict) -> str:
    out = [f"Grid on {s['episodes']} validation episodes from seed {s['grid_seed']} (FF + feedback, AvgPosErr [m]); "
           f"{s['grid_wall_s']:.0f} s.\n"]
    for key in sorted({(r["formation"], r["hierarchy"], r["condition"]) for r in s["grid"]}):
        rows = [r for r in s["grid"] if (r["formation"], r["hierarchy"], r["condition"]) == key]
        kps, kds = sorted({r["kp"] for r in rows}), sorted({r["kd"] for r in rows})
        out += [f"{key[0]}, {key[1]}, {key[2]}:\n", "| K_d \\ K_p | " + " | ".join(f"{k:g}" for k in kps) + " |",
                "|---" * (len(kps) + 1) + "|"]
        for kd in kds:
            vals = {r["kp"]: r["avg_pos_err"] for r in rows if r["kd"] == kd}
            out.append(f"| {kd:g} | " + " | ".join(f"{vals[k]:.4f}" for k in kps) + " |")
        out.append("")
    out.append(f"Test: {s['episodes']} episodes from seed {s['seed']} per cell, paired on the same episodes; "
               f"AvgPosErr / AvgDistErr [m], success. Wall {s['wall_s']:.0f} s in all.\n")
    out += ["| formation | hierarchy, condition | FF + PD (paper gains) | FF + P deadbeat | HM-DRL (shipped) | "
            "deadbeat − paper PD | deadbeat − HM-DRL | certified floor |", "|---|---|---|---|---|---|---|---|"]
    fmt = lambda r: f"{r['avg_pos_err']:.4f} / {r['avg_dist_err']:.4f}, {100 * r['success_rate']:.1f} %"  # noqa: E731
    for c in s["cells"]:
        d = {k: v["avg_pos_err"] for k, v in c["paired"].items()}
        fl = (f"{c['floor']['lower']:.4f} (deadbeat {c['floor']['deadbeat P above the floor'][0]:+.6f} ± "
              f"{c['floor']['deadbeat P above the floor'][1]:.6f})" if c.get("floor") else "—")
        out.append(f"| {c['formation']} | {c['hierarchy']}, {c['condition']} | {fmt(c['paper PD'])} | "
                   f"{fmt(c['deadbeat P'])} | {fmt(c['hm-drl'])} | {d['deadbeat P - paper PD'][0]:+.4f} ± "
                   f"{d['deadbeat P - paper PD'][1]:.4f} | {d['deadbeat P - hm-drl'][0]:+.4f} ± "
                   f"{d['deadbeat P - hm-drl'][1]:.4f} | {fl} |")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    cli.run(main)
