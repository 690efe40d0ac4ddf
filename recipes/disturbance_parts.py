"""What each part of a disturbance preset costs a no-learning controller (docs/disturbances.md).

    python recipes/disturbance_parts.py --out docs/results/disturbance_parts/paper
    python recipes/disturbance_parts.py --leader formation-aware --ff-source intent --controllers ff+pd \\
        --out docs/results/disturbance_parts/formation_aware
    python recipes/disturbance_parts.py --leader formation-aware --ff-source intent --controllers ff+pd \\
        --estimator kalman --leader-plan --observer on --out docs/results/disturbance_parts/link
    python recipes/disturbance_parts.py --leader formation-aware --ff-source intent --controllers ff+pd \\
        --estimator kalman --leader-plan --observer on --gains deadbeat --out docs/results/disturbance_parts/link_deadbeat

For each formation and controller, on the same ``--episodes`` test episodes from ``--seed``: nominal, each non-zero
part of ``--preset`` alone at its preset value, the whole preset, and the whole preset without its leader delay.
Writes ``parts.json`` and ``parts.md`` (AvgPosErr / AvgDistErr [m] / success) into ``--out``.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from hhypidrl import cli
from hhypidrl.agents.leader import LEADER_KINDS, leader_feasibility, make_leader_policy
from hhypidrl.config import (DISTURBANCE_PRESETS, ControlConfig, DisturbanceConfig, FormationConfig,
                             FormationEnvConfig, disturbance_preset)
from hhypidrl.envs import make_formation_env
from hhypidrl.follower_eval import controller_config, evaluate
from hhypidrl.runs import write_json


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--formations", nargs="+", default=["triangle", "line"])
    p.add_argument("--controllers", nargs="+", default=["ff+pd", "pd"], choices=["ff+pd", "pd"])
    p.add_argument("--leader", choices=LEADER_KINDS, default="shipped")
    p.add_argument("--ff-source", choices=("backward", "intent"), default="backward")
    p.add_argument("--estimator", choices=("none", "predict", "kalman"), default="none",
                   help="leader state over the link (docs/link.md)")
    p.add_argument("--leader-plan", action="store_true", help="the leader broadcasts its next k commands")
    p.add_argument("--observer", choices=("off", "on"), default="off",
                   help="the followers' disturbance observer, each part's actuator lag known")
    cli.add_gain_flags(p)
    p.add_argument("--preset", choices=sorted(set(DISTURBANCE_PRESETS) - {"nominal"}), default="disturbed")
    p.add_argument("--episodes", type=cli.episodes_type, default=200)
    p.add_argument("--seed", type=cli.seed_type, default=0)
    p.add_argument("--threads", type=cli.threads_type, default=1)
    p.add_argument("--out", type=cli.output_dir, required=True)
    args = p.parse_args(argv)
    if args.leader_plan and args.estimator == "none" and args.ff_source != "intent":
        p.error("--leader-plan broadcasts the leader's next commands for the estimator and the intent feed-forward; "
                "with --estimator none and --ff-source backward nothing uses them: give --estimator predict or "
                "kalman, or --ff-source intent")
    return args


def parts(preset: DisturbanceConfig) -> dict[str, DisturbanceConfig]:
    """Nominal, each non-zero field of ``preset`` alone, ``preset`` whole, and ``preset`` without its delay."""
    full = preset.to_dict()
    out = {"nominal": DisturbanceConfig()}
    out.update({f"{k} = {v}": DisturbanceConfig(**{k: v}) for k, v in full.items() if v})
    out["all"] = preset
    if full.get("leader_delay"):
        out["all but leader_delay"] = DisturbanceConfig(**{**full, "leader_delay": 0})
    return out


def main(argv=None) -> dict:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    t0, rows = time.perf_counter(), []
    for formation in args.formations:
        leader = make_leader_policy(args.leader, formation=formation)
        base = FormationEnvConfig(formation=FormationConfig(name=formation),
                                  feasibility=leader_feasibility(args.leader, formation=formation))
        for controller in args.controllers:
            control = controller_config(controller, ControlConfig(
                ff_source=args.ff_source, leader_estimator=args.estimator, leader_plan=args.leader_plan,
                disturbance_observer=args.observer == "on", **cli.gain_fields(args, base.world.dt)))
            for part, dist in parts(disturbance_preset(args.preset)).items():
                cfg = base.replace(control=control.replace(observer_lag_tau=dist.lag_tau if args.observer == "on"
                                                           else 0.0), disturbance=dist)
                s, _ = evaluate(lambda b, c=cfg: make_formation_env(c, num_envs=b, leader_policy=leader),
                                args.episodes, seed=args.seed)
                rows.append({"formation": formation, "controller": controller, "part": part,
                             **{k: s[k] for k in ("avg_pos_err", "avg_dist_err", "success_rate")}})
    summary = {"leader": args.leader, "ff_source": args.ff_source, "estimator": args.estimator,
               "leader_plan": args.leader_plan, "observer": args.observer, "gains": args.gains or "paper",
               "preset": args.preset, "episodes": args.episodes,
               "seed": args.seed, "rows": rows, "wall_s": time.perf_counter() - t0}
    write_json(summary, args.out / "parts.json")
    (args.out / "parts.md").write_text(table(summary))
    print(table(summary))
    return summary


def table(s: dict) -> str:
    cols = list(dict.fromkeys((r["formation"], r["controller"]) for r in s["rows"]))
    link = (f", estimator {s.get('estimator', 'none')}{' over the plan' if s.get('leader_plan') else ''}, observer "
            f"{s.get('observer', 'off')}" + (f", {s['gains']} gains" if s.get("gains", "paper") != "paper" else ""))
    head = (f"Leader {s['leader']}, {s['ff_source']} feed-forward{link}, parts of `{s['preset']}`; {s['episodes']} test "
            f"episodes from seed {s['seed']}; AvgPosErr / AvgDistErr [m] / success. Wall {s['wall_s']:.0f} s.\n\n"
            "| part | " + " | ".join(f"{f} {c}" for f, c in cols) + " |\n|---|" + "---|" * len(cols) + "\n")
    cell = {(r["formation"], r["controller"], r["part"]): r for r in s["rows"]}
    lines = []
    for part in dict.fromkeys(r["part"] for r in s["rows"]):
        vals = [cell.get((f, c, part)) for f, c in cols]
        lines.append(f"| {part} | " + " | ".join(
            f"{v['avg_pos_err']:.3f} / {v['avg_dist_err']:.3f} / {100 * v['success_rate']:.0f} %" for v in vals) + " |")
    return head + "\n".join(lines) + "\n"


if __name__ == "__main__":
    cli.run(main)
