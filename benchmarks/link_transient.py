"""Where the error of a long leader delay sits in an episode: the mean slot error per window of steps.

    python benchmarks/link_transient.py --delays 0 3 6 --json docs/results/link/transient.json

Behind the formation-aware leader, FF + PD on the intent feed-forward with the ``kalman`` leader estimator over the
leader's broadcast plan (``--estimator``/``--no-plan`` for the others), only ``leader_delay`` on: per window of steps
(0–6, 6–12, 12–24, 24–end) the mean slot error over the followers and the valid steps of ``--episodes`` episodes from
``--seed``. Before step ``k`` no message about the leader's motion has arrived, so no follower can know it moved: the
error left at long delays is the start-up transient, not the steady state (docs/link.md).
"""
from __future__ import annotations

import argparse
import time

import torch

from hhypidrl import cli
from hhypidrl.agents.leader import leader_feasibility, make_leader_policy
from hhypidrl.config import ControlConfig, DisturbanceConfig, FormationConfig, FormationEnvConfig
from hhypidrl.envs import make_formation_env
from hhypidrl.follower_eval import ZeroResidual, controller_config
from hhypidrl.rollouts import rollout_first_episodes
from hhypidrl.runs import write_json

WINDOWS = ((0, 6), (6, 12), (12, 24), (24, None))


def windows(error: torch.Tensor, valid: torch.Tensor) -> list[dict]:
    """Mean of ``error [B, T]`` over the ``valid [B, T]`` steps of each window, and the window's share of them."""
    total = valid.sum()
    out = []
    for lo, hi in WINDOWS:
        m = valid[:, lo:hi]
        out.append({"steps": f"{lo}-{hi if hi is not None else 'end'}",
                    "avg_pos_err": float((error[:, lo:hi] * m).sum() / m.sum().clamp_min(1)),
                    "share": float(m.sum() / total)})
    return out


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--formation", default="triangle", choices=["triangle", "line"])
    p.add_argument("--delays", nargs="+", type=cli.int_in(0, 50), default=[0, 3, 6])
    p.add_argument("--estimator", default="kalman", choices=["none", "predict", "kalman"])
    p.add_argument("--no-plan", action="store_true", help="without the leader's broadcast plan")
    p.add_argument("--episodes", type=cli.episodes_type, default=200)
    p.add_argument("--seed", type=cli.seed_type, default=0)
    p.add_argument("--json", type=cli.json_file, default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    leader = make_leader_policy("formation-aware", formation=args.formation)
    ctl = controller_config("ff+pd", ControlConfig(ff_source="intent")).replace(
        leader_estimator=args.estimator, leader_plan=not args.no_plan)
    if args.estimator == "kalman":
        ctl = ctl.replace(kalman_pos_std=1e-3, kalman_heading_std=1e-3)
    rows, t0 = [], time.perf_counter()
    for k in args.delays:
        cfg = FormationEnvConfig(formation=FormationConfig(name=args.formation), control=ctl,
                                 disturbance=DisturbanceConfig(leader_delay=k),
                                 feasibility=leader_feasibility("formation-aware", formation=args.formation))
        env = make_formation_env(cfg, num_envs=args.episodes, leader_policy=leader)
        env.set_seed(args.seed)
        with torch.no_grad():
            first = env.reset()
            ro = rollout_first_episodes(env, ZeroResidual(env.base_env.full_action_spec["followers", "action"].shape),
                                        cfg.world.max_steps, tensordict=first)
        done = ro["next", "done"][..., 0]
        valid = ~((done.long().cumsum(-1) - done.long()) > 0)
        error = ro["next", "followers", "position_error"][..., 0].mean(-1)
        rows.append({"leader_delay": k, "windows": windows(error, valid),
                     "step_mean": float((error * valid).sum() / valid.sum())})
        print(f"k = {k}: " + ", ".join(f"steps {w['steps']} {w['avg_pos_err']:.3f} m ({w['share']:.0%})"
                                       for w in rows[-1]["windows"]))
    result = {"formation": args.formation, "estimator": args.estimator, "plan": not args.no_plan,
              "episodes": args.episodes, "seed": args.seed, "rows": rows, "wall_s": time.perf_counter() - t0}
    if args.json:
        write_json(result, args.json)
    return result


if __name__ == "__main__":
    cli.run(main)
