"""The lowest AvgPosErr any follower controller could reach on the test episodes (issue 4).

    python recipes/tracking_bound.py --out docs/results/tracking_bound

Rolls out FF + PD on the test episodes (shipped leader, deterministic, nominal: ``--episodes`` from
``--seed``, the episodes of every Table 6 figure), keeps each follower's start and desired path (the
leader's, so the same for every controller) and computes, per episode and follower, certified bounds on
the least error sum a follower limited to ``v_f,max`` could reach knowing the whole path in advance
(:func:`hhypidrl.oracle.tracking_bounds`). Episodes keep the lengths the leader gives them (a controller
that meets the success criterion does not collide). Prints and writes ``bound.json`` and ``bound.md``:
the lower and upper bound on AvgPosErr, the greedy pursuit at full speed, and FF + PD from the same rollout.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

from hhypidrl.agents.leader import load_leader_policy
from hhypidrl.config import FormationConfig, FormationEnvConfig
from hhypidrl.envs import make_formation_env
from hhypidrl.formation_eval import ZeroResidual
from hhypidrl.oracle import tracking_bounds
from hhypidrl.rollouts import rollout_first_episodes
from hhypidrl.runs import write_json
from hhypidrl.stats import mean_ci

PAPER = {"triangle": 0.191}


def episodes(formation: str, n: int, seed: int, leader) -> dict:
    """FF + PD on ``n`` test episodes: starts ``[E, N, 2]``, desired paths ``[E, T, N, 2]``, step mask
    ``[E, T]`` and the per-step formation-mean position error ``[E, T]``."""
    cfg = FormationEnvConfig(formation=FormationConfig(name=formation), leader_deterministic=True)
    cfg = cfg.replace(control=cfg.control.replace(use_rl=False))
    env = make_formation_env(cfg, num_envs=n, leader_policy=leader)
    env.set_seed(seed)
    with torch.no_grad():
        first = env.reset()
        ro = rollout_first_episodes(env, ZeroResidual(env.full_action_spec["followers", "action"].shape),
                                    cfg.world.max_steps, tensordict=first)
    nxt = ro.get("next")
    done = nxt.get("done")[..., 0]
    valid = ~((done.long().cumsum(-1) - done.long()) > 0)
    collided = (nxt.get("collision")[..., 0] & valid).any(-1)
    return {"p0": first.get(("followers", "position")), "desired": nxt.get(("followers", "desired_position")),
            "valid": valid, "pos_err": nxt.get(("followers", "position_error"))[..., 0].mean(-1),
            "collided": collided, "step": cfg.follower.max_speed * cfg.world.dt}


def bound(formation: str, args, leader) -> dict:
    ep = episodes(formation, args.episodes, args.seed, leader)
    e, t, n, _ = ep["desired"].shape
    t0 = time.perf_counter()
    flat = lambda x: x.transpose(1, 2).reshape(e * n, t, 2)  # noqa: E731  [E, T, N, 2] -> [E N, T, 2]
    b = tracking_bounds(ep["p0"].reshape(e * n, 2), flat(ep["desired"]),
                        ep["valid"].unsqueeze(1).expand(e, n, t).reshape(e * n, t), ep["step"], iters=args.iters)
    wall = time.perf_counter() - t0
    steps = ep["valid"].sum(-1).double()
    per_episode = {k: v.reshape(e, n).sum(-1) / (n * steps) for k, v in b.items()}
    per_episode["ff_pd"] = (ep["pos_err"].double() * ep["valid"]).sum(-1) / steps
    row = {"formation": formation, "episodes": e, "seed": args.seed, "iters": args.iters, "solve_wall_s": wall,
           "ff_pd_collisions": int(ep["collided"].sum()), "step_limit_m": ep["step"],
           "paper_avg_pos_err": PAPER.get(formation)}
    for k, v in per_episode.items():
        row[k], row[k + "_ci95"] = mean_ci(v)
    row["gap_max"] = float((b["upper"] - b["lower"]).max())
    row["share_of_episodes_lower_above_paper"] = (float((per_episode["lower"] > PAPER[formation]).double().mean())
                                                  if formation in PAPER else None)
    print(f"{formation:8s} AvgPosErr: lower bound {row['lower']:.4f}, upper {row['upper']:.4f}, greedy "
          f"{row['greedy']:.3f}, FF + PD {row['ff_pd']:.3f} ({wall:.1f} s)", flush=True)
    return row


def markdown(rows: list[dict], command: str) -> str:
    lines = [f"Command: `{command}`; FF + PD rollouts of the test episodes (shipped leader, deterministic, nominal).",
             "",
             "| formation | episodes (seed) | lowest possible AvgPosErr: certified lower bound | reached by a path "
             "(upper bound) | greedy pursuit at v_f,max | FF + PD (same rollout) | paper HM-DRL | solve |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        paper = f"{r['paper_avg_pos_err']:.3f}" if r["paper_avg_pos_err"] is not None else "—"
        lines.append(f"| {r['formation']} | {r['episodes']} ({r['seed']}) | {r['lower']:.4f} | {r['upper']:.4f} | "
                     f"{r['greedy']:.3f} | {r['ff_pd']:.3f} ± {r['ff_pd_ci95']:.3f} | {paper} | "
                     f"{r['iters']} iterations, {r['solve_wall_s']:.0f} s |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--formations", nargs="+", default=["triangle", "line"])
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--iters", type=int, default=4000, help="primal-dual iterations")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    if args.episodes < 1 or args.iters < 1:
        raise SystemExit("error: --episodes and --iters must be >= 1")
    torch.set_num_threads(args.threads)
    leader = load_leader_policy()
    rows = [bound(f, args, leader) for f in args.formations]
    if args.out is not None:
        command = "python recipes/tracking_bound.py " + " ".join(sys.argv[1:] if argv is None else argv)
        args.out.mkdir(parents=True, exist_ok=True)
        write_json({"command": command, "rows": rows}, args.out / "bound.json")
        (args.out / "bound.md").write_text(markdown(rows, command))
        print(f"wrote {args.out / 'bound.json'}, {args.out / 'bound.md'}")
    return rows


if __name__ == "__main__":
    main()
