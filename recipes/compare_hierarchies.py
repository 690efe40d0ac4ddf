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

``--link`` (issue 20) adds a third hierarchy to the nominal / disturbed / harsh cells, **link-aware**: the
formation-aware leader broadcasting its next ``k`` commands (``leader_plan``), the ``kalman`` leader estimator and
the followers' disturbance observer (the condition's actuator lag known), under FF + PD and under the residual
trained on that stack under ``disturbed`` (``assets/followers_<formation>_fa_disturbed_kalman_plan_dob.pt``, or
``--link-residual FORMATION:PATH``); pairs link-aware − formation-aware. ``harsh`` is the preset beyond every range
of ``disturbed`` (nothing is tuned or trained on it; the formation-aware hierarchy uses its ``disturbed`` residual).

``--follower-accel A [A ...]`` (issue 19) adds the conditions ``a_f=A``: nominal, the followers' acceleration
limited to ``A`` m/s^2 in the actuator, and a third hierarchy, **accel-aware**: the leader shipped for that limit
(``assets/leader_<formation>_a<A>.pt``, trained under the formation's speed *and* acceleration limits), FF + the
square-root law (``ControlConfig.feedback = "sqrt"``) on the intent feed-forward, and HM-DRL with the residual
shipped for it (``assets/followers_<formation>_fa_a<A>.pt``); pairs accel-aware − formation-aware and − paper, and
the certified floor of any controller under the limit behind the accel-aware leader (:mod:`hhypidrl.accel_floor`).
``--accel-sweep A ...`` evaluates every hierarchy's FF + PD and HM-DRL at each limit (and unlimited), writes
``accel_sweep.json`` and ``accel_sweep.png`` (AvgPosErr against ``a_f``), and at the first ``--follower-accel``
draws one episode of the three hierarchies' HM-DRL side by side (``trajectories_a<A>.png`` and ``.gif``).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from hhypidrl import cli
from hhypidrl.envs import make_formation_env
from hhypidrl.follower_eval import evaluate, evaluate_with_ff_pd, paired_difference
from hhypidrl.hierarchies import ACCEL_HIERARCHY, ALL_HIERARCHIES, HIERARCHIES, LINK_HIERARCHY, stack
from hhypidrl.runs import write_json
from hhypidrl.stats import mean_ci

CONTROLLERS = ("ff+pd", "hm-drl")
FORMATIONS = ("triangle", "line")


def residual_arg(text: str) -> tuple[str, Path]:
    formation, sep, path = text.partition(":")
    if not sep or not formation or not path:
        raise argparse.ArgumentTypeError(f"expected FORMATION:PATH, got {text!r}")
    if not Path(path).exists():
        raise argparse.ArgumentTypeError(f"{path} does not exist")
    return formation, Path(path)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--formations", nargs="+", default=list(FORMATIONS), choices=FORMATIONS)
    p.add_argument("--conditions", nargs="+", default=["nominal", "disturbed"], choices=["nominal", "disturbed", "harsh"])
    p.add_argument("--link", action="store_true",
                   help="add the link-aware hierarchy to the nominal/disturbed/harsh cells (issue 20, docs/link.md)")
    p.add_argument("--link-residual", type=residual_arg, action="append", default=[], metavar="FORMATION:PATH",
                   help="the link-aware hierarchy's residual (default: the one shipped for it)")
    p.add_argument("--disturbed-residual", type=residual_arg, action="append", default=[],
                   metavar="FORMATION:PATH", help="formation-aware residual for the disturbed condition")
    p.add_argument("--follower-accel", type=cli.follower_accel_type, nargs="*", default=[], metavar="A_F",
                   help="add the conditions a_f=A_F (followers' acceleration limited; the accel-aware hierarchy)")
    p.add_argument("--accel-sweep", type=cli.follower_accel_type, nargs="*", default=[], metavar="A_F",
                   help="also AvgPosErr of every hierarchy against these limits and unlimited (accel_sweep.png); "
                        "needs --follower-accel (its first value picks the accel-aware stack)")
    p.add_argument("--conditions-only", action="store_true",
                   help="skip the nominal/disturbed cells (only the --follower-accel ones and the sweep)")
    p.add_argument("--episodes", type=cli.episodes_type, default=200)
    p.add_argument("--seed", type=cli.seed_type, default=0)
    p.add_argument("--threads", type=cli.threads_type, default=1)
    p.add_argument("--device", type=cli.device_type, default="cpu")
    p.add_argument("--out", type=cli.output_dir, default=Path("runs/hierarchies"))
    args = p.parse_args(argv)
    if args.accel_sweep and not args.follower_accel:
        p.error("--accel-sweep needs --follower-accel (the accel-aware stack it sweeps)")
    if args.episodes < 2:
        p.error("--episodes must be >= 2 here: every cell is paired (the 95 % interval of a paired difference over "
                "one episode is undefined)")
    if args.conditions_only and not args.follower_accel:
        p.error("--conditions-only skips the --conditions cells and keeps only the --follower-accel ones: give "
                "--follower-accel (without it nothing is evaluated)")
    if args.link and args.conditions_only:
        p.error("--link adds the link-aware hierarchy to the --conditions cells, which --conditions-only skips")
    for flag, given in (("--link-residual", args.link_residual), ("--disturbed-residual", args.disturbed_residual)):
        seen = set()
        for formation, path in given:
            if formation not in FORMATIONS:
                p.error(f"{flag} {formation}:{path}: unknown formation {formation!r} (choose from "
                        f"{', '.join(FORMATIONS)})")
            if formation not in args.formations:
                p.error(f"{flag} {formation}:{path}: {formation} is not in --formations "
                        f"({' '.join(args.formations)}), so this residual would never be used")
            if formation in seen:
                p.error(f"{flag} gives formation {formation} twice; give one residual per formation")
            seen.add(formation)
    if args.link_residual and not args.link:
        p.error("--link-residual is the residual of the link-aware hierarchy, which only --link adds: give --link")
    if args.disturbed_residual and ("disturbed" not in args.conditions or args.conditions_only):
        p.error("--disturbed-residual is the formation-aware residual of the disturbed condition: give --conditions "
                "with disturbed (and no --conditions-only)")
    return args


def paired_steps(a: dict, b: dict) -> tuple[float, float, int]:
    """Mean and 95 % half-width of ``a - b`` in episode steps over the episodes both leaders reached, and their
    number."""
    ea, eb = a["per_episode"], b["per_episode"]
    both = [sa - sb for sa, sb, ra, rb in zip(ea["steps"], eb["steps"], ea["reached"], eb["reached"]) if ra and rb]
    return (*mean_ci(both), len(both)) if both else (float("nan"), float("nan"), 0)


def run_cell(formation: str, condition: str, hierarchy: str, args, residual: Path | None = None,
             follower_accel: float | None = None) -> dict:
    """FF + PD and HM-DRL of one hierarchy on one formation and condition (``residual`` overrides its own)."""
    leader, hm, policy, own = stack(formation, hierarchy, condition, follower_accel, follower_accel, args.device,
                                    residual)
    summary, ref, paired, traj = evaluate_with_ff_pd(hm, args.episodes, leader=leader, policy=policy, seed=args.seed,
                                                     device=args.device)
    cells = {"ff+pd": ref, "hm-drl": summary}
    for r in cells.values():
        ep = r["per_episode"]
        reached = [n for n, ok in zip(ep["steps"], ep["reached"]) if ok]
        r["leader_steps_reached"] = sum(reached) / len(reached) if reached else float("nan")
    cells["residual"], cells["ff_source"] = str(residual or own), hm.control.ff_source
    cells["feedback"], cells["trajectory"] = hm.control.feedback, traj
    cells["hm-drl - ff+pd"] = {k: list(v) for k, v in paired.items()}
    return cells


def accel_floor(formation: str, follower_accel: float, args) -> dict:
    """The certified floor of any follower controller limited to ``v_f,max`` and ``follower_accel`` behind the
    accel-aware leader on the test episodes (mean of the per-episode lower bounds, and the upper bound)."""
    from hhypidrl.tracking_floor import error_sum_bounds, floor_config, floor_episodes, per_episode_mean
    leader, hm, _, _ = stack(formation, ACCEL_HIERARCHY, "nominal", follower_accel, follower_accel, args.device)
    cfg = floor_config(formation, hm.feasibility, max_accel=follower_accel, ff_source="intent")
    ep = floor_episodes(cfg, args.episodes, args.seed, leader)
    b = error_sum_bounds(ep)
    lower, upper = per_episode_mean(b["accel_lower"], ep["valid"]), per_episode_mean(b["accel_upper"], ep["valid"])
    return {"lower": float(lower.mean()), "upper": float(upper.mean()), "per_episode_lower": lower.tolist()}


def sweep(formations: list[str], limits: list[float], stack_accel: float, args) -> list[dict]:
    """AvgPosErr (and smoothness) of every hierarchy's FF + PD and HM-DRL at each limit and unlimited."""
    rows = []
    for formation in formations:
        for a_f in [None, *sorted(limits, reverse=True)]:
            for h in (*HIERARCHIES, ACCEL_HIERARCHY):
                leader, hm, policy, _ = stack(formation, h, "nominal", a_f, stack_accel, args.device)
                for c, cfg, pol in (("ff+pd", hm.replace(control=hm.control.replace(use_rl=False)), None),
                                    ("hm-drl", hm, policy)):
                    s, _ = evaluate(lambda b: make_formation_env(cfg, num_envs=b, device=args.device,
                                                                 leader_policy=leader), args.episodes, policy=pol,
                                    seed=args.seed)
                    rows.append({"formation": formation, "hierarchy": h, "controller": c, "follower_accel": a_f,
                                 **{k: s[k] for k in ("avg_pos_err", "avg_pos_err_ci95", "avg_dist_err",
                                                      "success_rate", "accel_p95", "jerk_p95")}})
                    print(f"  sweep {formation:8s} a_f={'inf' if a_f is None else f'{a_f:g}':4s} {h:16s} {c:7s}: "
                          f"AvgPosErr {s['avg_pos_err']:.3f}, success {100 * s['success_rate']:.1f} %", flush=True)
    return rows


def _pair(a: dict, b: dict) -> dict:
    return {"avg_pos_err": list(paired_difference(a, b, "avg_pos_err")),
            "avg_dist_err": list(paired_difference(a, b, "avg_dist_err")), "steps_both_reached": list(paired_steps(a, b))}


def main(argv=None) -> dict:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    disturbed, link_residuals = dict(args.disturbed_residual), dict(args.link_residual)
    t0, results = time.perf_counter(), []
    conditions = [] if args.conditions_only else [(c, None) for c in args.conditions]
    conditions += [(f"a_f={a:g}", a) for a in args.follower_accel]
    trajectories = {}
    for formation in args.formations:
        for condition, a_f in conditions:
            hierarchies = (*HIERARCHIES, ACCEL_HIERARCHY) if a_f else (*HIERARCHIES, *[LINK_HIERARCHY] * args.link)
            fa_residual = disturbed.get(formation) if condition == "disturbed" else None
            cell = {"formation": formation, "condition": condition, "follower_accel": a_f}
            for h in hierarchies:
                override = {"formation-aware": fa_residual, LINK_HIERARCHY: link_residuals.get(formation)}.get(h)
                cell[h] = run_cell(formation, condition, h, args, override, a_f)
                trajectories[(formation, condition, h)] = cell[h].pop("trajectory")
            paired = {}
            for c in CONTROLLERS:
                paired[f"{c}: formation-aware - paper"] = _pair(cell["formation-aware"][c], cell["paper"][c])
                if LINK_HIERARCHY in hierarchies:
                    paired[f"{c}: {LINK_HIERARCHY} - formation-aware"] = _pair(cell[LINK_HIERARCHY][c],
                                                                             cell["formation-aware"][c])
                if a_f:
                    for other in HIERARCHIES:
                        paired[f"{c}: {ACCEL_HIERARCHY} - {other}"] = _pair(cell[ACCEL_HIERARCHY][c], cell[other][c])
            for h in hierarchies:
                paired[f"{h}: hm-drl - ff+pd"] = cell[h].pop("hm-drl - ff+pd")
            cell["paired"] = paired
            if a_f:
                cell["floor"] = accel_floor(formation, a_f, args)
                hm = cell[ACCEL_HIERARCHY]["hm-drl"]["per_episode"]["avg_pos_err"]
                ff = cell[ACCEL_HIERARCHY]["ff+pd"]["per_episode"]["avg_pos_err"]
                fl = cell["floor"].pop("per_episode_lower")
                cell["paired"]["accel-aware above the floor"] = {
                    "hm-drl": list(mean_ci([x - y for x, y in zip(hm, fl)])),
                    "ff+pd": list(mean_ci([x - y for x, y in zip(ff, fl)]))}
            for h in hierarchies:
                for c in CONTROLLERS:
                    cell[h][c].pop("per_episode")
            results.append(cell)
    summary = {"episodes": args.episodes, "seed": args.seed, "cells": results}
    if args.accel_sweep:
        from hhypidrl.plotting.formation import animate_formations, fig_formations_side_by_side
        from hhypidrl.plotting.hierarchy import fig_accel_sweep
        stack_accel = args.follower_accel[0]
        rows = sweep(args.formations, args.accel_sweep, stack_accel, args)
        rows += [{"formation": c["formation"], "hierarchy": ACCEL_HIERARCHY, "controller": "floor",
                  "follower_accel": c["follower_accel"], "avg_pos_err": c["floor"]["lower"]}
                 for c in results if c.get("floor")]
        write_json({"episodes": args.episodes, "seed": args.seed, "stack_accel": stack_accel, "rows": rows},
                   args.out / "accel_sweep.json")
        summary["figures"] = [str(fig_accel_sweep(rows, args.out / "accel_sweep.png", args.formations))]
        for formation in args.formations:
            cond = f"a_f={stack_accel:g}"
            trajs = {f"{h}: HM-DRL": trajectories[(formation, cond, h)] for h in (*HIERARCHIES, ACCEL_HIERARCHY)}
            stem = args.out / f"trajectories_{formation}_a{stack_accel:g}"
            title = f"{formation}, followers limited to {stack_accel:g} m/s², test episode 0 (seed {args.seed})"
            summary["figures"] += [str(fig_formations_side_by_side(trajs, stem.with_suffix(".png"), title=title)),
                                   str(animate_formations(trajs, stem.with_suffix(".gif")))]
    summary["wall_s"] = time.perf_counter() - t0
    write_json(summary, args.out / "hierarchies.json")
    (args.out / "hierarchies.md").write_text(table(summary))
    print(table(summary))
    return summary


def table(s: dict) -> str:
    out = [f"{s['episodes']} test episodes from seed {s['seed']} per cell, paired on the same episodes; "
           f"AvgPosErr / AvgDistErr [m], success, leader mean steps (successful leader episodes). "
           f"Wall {s['wall_s']:.0f} s.\n"]
    if any(not c.get("follower_accel") for c in s["cells"]):
        out += ["| formation, condition | paper hierarchy: FF + PD | HM-DRL | formation-aware: FF + PD (intent) | "
                "HM-DRL | HM-DRL formation-aware − paper | leader steps formation-aware − paper |",
                "|---|---|---|---|---|---|---|"]
    fmt = lambda r: f"{r['avg_pos_err']:.3f} / {r['avg_dist_err']:.3f}, {100 * r['success_rate']:.1f} %"  # noqa: E731
    for c in s["cells"]:
        if c.get("follower_accel"):
            continue
        p, f, d = c["paper"], c["formation-aware"], c["paired"]
        hm = d["hm-drl: formation-aware - paper"]
        steps = hm["steps_both_reached"]
        out.append(f"| {c['formation']}, {c['condition']} | {fmt(p['ff+pd'])} | {fmt(p['hm-drl'])}, "
                   f"{p['hm-drl']['leader_steps_reached']:.1f} steps | {fmt(f['ff+pd'])} | {fmt(f['hm-drl'])}, "
                   f"{f['hm-drl']['leader_steps_reached']:.1f} steps | {hm['avg_pos_err'][0]:+.3f} ± {hm['avg_pos_err'][1]:.3f}"
                   f" / {hm['avg_dist_err'][0]:+.3f} ± {hm['avg_dist_err'][1]:.3f} | {steps[0]:+.1f} ± {steps[1]:.1f} "
                   f"({steps[2]} episodes) |")
    out += link_table(s)
    out += accel_table(s)
    out.append("\nHM-DRL − FF + PD within each hierarchy (paired, AvgPosErr / AvgDistErr [m]):\n")
    for c in s["cells"]:
        hs = [h for h in ALL_HIERARCHIES if h in c]
        parts = [f"{h} {c['paired'][f'{h}: hm-drl - ff+pd']['avg_pos_err'][0]:+.4f} ± "
                 f"{c['paired'][f'{h}: hm-drl - ff+pd']['avg_pos_err'][1]:.4f} / "
                 f"{c['paired'][f'{h}: hm-drl - ff+pd']['avg_dist_err'][0]:+.4f}" for h in hs]
        out.append(f"- {c['formation']}, {c['condition']}: " + "; ".join(parts))
    return "\n".join(out) + "\n"


def link_table(s: dict) -> list[str]:
    """The link-aware cells: the formation-aware leader broadcasting its plan, the ``kalman`` estimator and the
    disturbance observer under FF + PD and under its residual, paired against the formation-aware hierarchy."""
    cells = [c for c in s["cells"] if LINK_HIERARCHY in c]
    if not cells:
        return []
    fmt = lambda r: f"{r['avg_pos_err']:.3f} / {r['avg_dist_err']:.3f}, {100 * r['success_rate']:.1f} %"  # noqa: E731
    out = ["\nThe link-aware hierarchy (formation-aware leader broadcasting its next k commands, `kalman` leader "
           "estimator, disturbance observer with the condition's lag known; its residual trained under `disturbed`)"
           ":\n", "| formation, condition | link-aware: FF + PD | HM-DRL | FF + PD link-aware − formation-aware | "
           "HM-DRL link-aware − formation-aware |", "|---|---|---|---|---|"]
    for c in cells:
        lk, d = c[LINK_HIERARCHY], c["paired"]
        pf, ph = (d[f"{k}: {LINK_HIERARCHY} - formation-aware"]["avg_pos_err"] for k in CONTROLLERS)
        out.append(f"| {c['formation']}, {c['condition']} | {fmt(lk['ff+pd'])} | {fmt(lk['hm-drl'])} | "
                   f"{pf[0]:+.3f} ± {pf[1]:.3f} | {ph[0]:+.3f} ± {ph[1]:.3f} |")
    return out


def accel_table(s: dict) -> list[str]:
    """The acceleration-limited cells: three hierarchies, the floor, smoothness, the pairs."""
    cells = [c for c in s["cells"] if c.get("follower_accel")]
    if not cells:
        return []
    fmt = lambda r: (f"{r['avg_pos_err']:.3f} / {r['avg_dist_err']:.3f}, {100 * r['success_rate']:.1f} %, "  # noqa: E731
                     f"a p95 {r['accel_p95']:.2f}, jerk p95 {r['jerk_p95']:.0f}")
    out = ["\nFollowers with a finite acceleration (nominal otherwise): AvgPosErr / AvgDistErr [m], success, the "
           "followers' acceleration p95 [m/s²] and jerk p95 [m/s³]; accel-aware: the leader shipped for the limit "
           "(leader_<F>_a3.pt), FF + square-root law, its residual.\n",
           "| formation, a_f | controller | paper hierarchy | formation-aware | accel-aware | certified floor "
           "(accel-aware leader) |", "|---|---|---|---|---|---|"]
    for c in cells:
        for ctl in CONTROLLERS:
            fl = c["floor"]
            out.append(f"| {c['formation']}, {c['follower_accel']:g} | {ctl} | {fmt(c['paper'][ctl])} | "
                       f"{fmt(c['formation-aware'][ctl])} | {fmt(c[ACCEL_HIERARCHY][ctl])}, leader "
                       f"{c[ACCEL_HIERARCHY][ctl]['leader_steps_reached']:.1f} steps | {fl['lower']:.4f} "
                       f"(upper {fl['upper']:.4f}) |")
    out.append("\nPaired on the same episodes (AvgPosErr [m], mean ± 95 %):\n")
    for c in cells:
        d = c["paired"]
        parts = [f"{k} {d[k]['avg_pos_err'][0]:+.3f} ± {d[k]['avg_pos_err'][1]:.3f}"
                 for k in (f"hm-drl: {ACCEL_HIERARCHY} - formation-aware", f"hm-drl: {ACCEL_HIERARCHY} - paper")]
        above = d["accel-aware above the floor"]
        parts += [f"accel-aware above the floor: FF + PD {above['ff+pd'][0]:+.4f} ± {above['ff+pd'][1]:.4f}, "
                  f"HM-DRL {above['hm-drl'][0]:+.4f} ± {above['hm-drl'][1]:.4f}"]
        out.append(f"- {c['formation']}, a_f = {c['follower_accel']:g}: " + "; ".join(parts))
    return out


if __name__ == "__main__":
    cli.run(main)
