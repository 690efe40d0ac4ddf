"""The formation's error against the radio link: leader message delay and leader pose noise (issue 20; docs/link.md).

    python recipes/delay_sweep.py --out docs/results/link/delay_sweep
    python recipes/delay_sweep.py --follower-accel 3 --out docs/results/link/delay_sweep_a3

Behind the formation-aware leader of each formation (``--follower-accel A``: the one trained for followers limited
to ``A`` m/s², with the square-root feedback), on the same ``--episodes`` test episodes from ``--seed`` per point:
``leader_delay = 0 … 6`` steps with every other disturbance off, and leader pose noise ``σ = 0 … 0.1 m`` (heading
``σ / 4`` rad per metre, the ``disturbed`` preset's ratio) without delay. One line per controller stack: FF + PD as
received, with the ``predict`` and the ``kalman`` leader estimator (the filter is told the point's noise, as a user
sets it from the sensor's datasheet), ``predict`` and ``kalman`` over the leader's broadcast plan
(``leader_plan``), HM-DRL on top of ``kalman`` with and without the plan (the residual shipped for the
hierarchy), and FF + P on deadbeat gains over ``kalman`` and the plan (docs/gains.md).
Writes ``delay_sweep.json`` and ``delay_sweep.png`` (error on a log axis) into ``--out``.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from tqdm import tqdm

from hhypidrl import cli
from hhypidrl.agents.followers import load_follower_policy, shipped_followers_path
from hhypidrl.agents.leader import leader_feasibility, make_leader_policy
from hhypidrl.control import gain_fields
from hhypidrl.config import ControlConfig, DisturbanceConfig, FollowerConfig, FormationConfig, FormationEnvConfig
from hhypidrl.envs import make_formation_env
from hhypidrl.follower_eval import controller_config, evaluate
from hhypidrl.plotting.link import fig_link_sweep
from hhypidrl.runs import write_json

STACKS = {"ff+pd": ("ff+pd", "none", False), "ff+pd+predict": ("ff+pd", "predict", False),
          "ff+pd+predict+plan": ("ff+pd", "predict", True),
          "ff+pd+kalman": ("ff+pd", "kalman", False), "ff+pd+kalman+plan": ("ff+pd", "kalman", True),
          "hm-drl+kalman": ("hm-drl", "kalman", False), "hm-drl+kalman+plan": ("hm-drl", "kalman", True),
          "ff+p-deadbeat+kalman+plan": ("ff+pd", "kalman", True)}
#: stacks on other than the paper's gains (``hhypidrl.control.GAINS``; docs/gains.md)
STACK_GAINS = {"ff+p-deadbeat+kalman+plan": "deadbeat"}
DELAYS = (0, 1, 2, 3, 4, 5, 6)
NOISES = (0.0, 0.01, 0.02, 0.05, 0.1)
HEADING_PER_METRE = 0.25


def label(stack: str) -> str:
    """``"FF + PD + kalman"`` for ``"ff+pd+kalman"``: the line's name in the figure and the table."""
    names = {"ff": "FF", "pd": "PD", "hm-drl": "HM-DRL", "p-deadbeat": "P (deadbeat)"}
    return " + ".join(names.get(p, p) for p in stack.split("+"))


def link_points(delays, noises) -> list[tuple[str, float, DisturbanceConfig]]:
    """``(axis, value, disturbance)`` of every sweep point: each delay alone, each pose noise alone."""
    pts = [("leader_delay", k, DisturbanceConfig(leader_delay=k)) for k in delays]
    pts += [("leader_pos_noise", s, DisturbanceConfig(leader_pos_noise=s, leader_heading_noise=HEADING_PER_METRE * s))
            for s in noises]
    return pts


def stack_control(controller: str, estimator: str, plan: bool, disturbance: DisturbanceConfig, base: ControlConfig,
                  residual=None) -> ControlConfig:
    """The law of one stack at one point; the ``kalman`` filter assumes the point's pose noise (floor 1 mm)."""
    ctl = controller_config(controller, base).replace(leader_estimator=estimator, leader_plan=plan)
    if estimator == "kalman":
        pos = max(disturbance.leader_pos_noise, 1e-3)
        ctl = ctl.replace(kalman_pos_std=pos, kalman_heading_std=max(disturbance.leader_heading_noise, 1e-3))
    return residual.residual_control(ctl) if residual is not None else ctl


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--formations", nargs="+", default=["triangle", "line"])
    p.add_argument("--stacks", nargs="+", default=list(STACKS), choices=list(STACKS))
    p.add_argument("--delays", nargs="+", type=cli.int_in(0, 50), default=list(DELAYS))
    p.add_argument("--noises", nargs="+", type=cli.float_in(0.0, 10.0), default=list(NOISES))
    p.add_argument("--follower-accel", type=cli.follower_accel_type, default=None, metavar="A_F",
                   help=cli.FOLLOWER_ACCEL_HELP)
    cli.add_episode_flags(p)
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--out", type=cli.output_dir, required=True)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    a_f = args.follower_accel
    base = ControlConfig(ff_source="intent", feedback="sqrt" if a_f else "pd")
    points = link_points(args.delays, args.noises)
    jobs = [(f, s, pt) for f in args.formations for s in args.stacks for pt in points]
    t0, rows = time.perf_counter(), []
    leaders, residuals = {}, {}
    for formation, stack, (axis, value, disturbance) in tqdm(jobs, disable=args.no_progress, desc="link sweep"):
        if formation not in leaders:
            leaders[formation] = make_leader_policy("formation-aware", device=args.device, formation=formation,
                                                    follower_accel=a_f)
        controller, estimator, plan = STACKS[stack]
        gains = gain_fields(STACK_GAINS.get(stack, "paper"), FormationEnvConfig().world.dt)
        residual = None
        if controller == "hm-drl":
            if formation not in residuals:
                path = shipped_followers_path(formation, "formation-aware", follower_accel=a_f)
                residuals[formation] = load_follower_policy(path, device=args.device)
            residual = residuals[formation]
        config = FormationEnvConfig(
            formation=FormationConfig(name=formation), disturbance=disturbance,
            control=stack_control(controller, estimator, plan, disturbance, base.replace(**gains), residual),
            follower=FollowerConfig(max_accel=a_f or 0.0),
            feasibility=leader_feasibility("formation-aware", formation=formation, follower_accel=a_f))
        summary, _ = evaluate(lambda b: make_formation_env(config, num_envs=b, device=args.device,
                                                           leader_policy=leaders[formation]),
                              args.episodes, policy=residual, seed=args.seed)
        rows.append({"formation": formation, "stack": label(stack), "axis": axis, "value": value,
                     **{k: summary[k] for k in ("avg_pos_err", "avg_pos_err_ci95", "avg_dist_err", "success_rate",
                                                "accel_p95")}})
    wall = time.perf_counter() - t0
    result = {"rows": rows, "episodes": args.episodes, "seed": args.seed, "follower_accel": a_f, "wall_s": wall,
              "heading_noise_per_metre": HEADING_PER_METRE, "threads": args.threads}
    result["figure"] = str(fig_link_sweep(rows, args.out / "delay_sweep.png", args.formations))
    write_json(result, args.out / "delay_sweep.json")
    for axis in ("leader_delay", "leader_pos_noise"):
        for formation in args.formations:
            print(f"{formation}, AvgPosErr [m] against {axis}:")
            values = sorted({r["value"] for r in rows if r["axis"] == axis})
            print("  " + " " * 24 + " ".join(f"{v:>7g}" for v in values))
            for stack in dict.fromkeys(r["stack"] for r in rows):
                errs = {r["value"]: r["avg_pos_err"] for r in rows
                        if r["axis"] == axis and r["formation"] == formation and r["stack"] == stack}
                print(f"  {stack:<24}" + " ".join(f"{errs[v]:7.3f}" for v in values))
    print(f"{len(rows)} points x {args.episodes} episodes (seed {args.seed}) in {wall:.0f} s; wrote {args.out}")
    return result


if __name__ == "__main__":
    cli.run(main)
