"""The lowest AvgPosErr any follower controller could reach on the test episodes (issue 4).

    python recipes/tracking_bound.py --out docs/results/tracking_bound
    python recipes/tracking_bound.py --leader formation-aware --ff-source intent \\
        --out docs/results/tracking_bound_formation_aware_intent

Part 1: rolls out FF + PD on the test episodes (``--leader``, default the shipped paper leader; deterministic,
nominal: ``--episodes`` from ``--seed``, the episodes of every Table 6 figure) with collisions switched off, so
that every episode has the length the leader gives it (reached, left the region, or 300 steps; a controller that
meets the success criterion does not collide). Keeps each follower's start and desired path (the leader's, the same
for every controller) and computes, per episode and follower, certified bounds on the least error sum a
follower limited to ``v_f,max`` could reach knowing the whole path in advance
(:func:`hhypidrl.oracle.tracking_bounds`, through :mod:`hhypidrl.tracking_floor`), and the error of greedy pursuit
at full speed.

``--ff-source`` (``backward``, the paper's, or ``intent``) is the feed-forward of the FF + PD in every part, so
the oracle residuals of parts 2 and 3 sit on it too; the floor of part 1 does not depend on it.

Part 2: FF + PD plus :class:`PreviewResidual`, the residual that knows the leader's next move and
cancels the error in one step as far as its authority ``a_scaling`` allows (``--authority``), tested like
every controller (collisions on). It shows what perfect one-step anticipation is worth at the paper's
``a_scaling = 1 m/s``.

Part 3 (``--plan-iters``, 0 to skip): a residual that knows the leader's *whole* path, at the paper's
authority: one open-loop action sequence per episode, optimised through the env's own follower dynamics
(:func:`hhypidrl.oracle.plan_residual`), then replayed in the env (:class:`OpenLoopResidual`, collisions
on) and measured like every controller. An achievable AvgPosErr for any residual with ``a_scaling = 1 m/s``.

``--leader-checkpoint F`` tests behind another learned leader (one trained under another follower acceleration limit
plans for ``--follower-accel``'s), ``--leader-escape`` behind the scripted edge escape on top of it.

``--follower-accel A`` (SPEC §13, issue 19): the followers' actuator limits their acceleration to ``A`` m/s^2
(``FollowerConfig.max_accel``) in every rollout (the FF + PD and its episodes, the preview residual's), and part 1
adds the floor under that limit as well (:func:`hhypidrl.accel_floor.accel_tracking_bounds`: a second-order cone
program per follower, from rest) beside the speed-only one on the same episodes. Part 3 is skipped under the limit:
its simulation of the followers (:func:`hhypidrl.oracle.simulate_hybrid_followers`) has no acceleration limit.
``--horizons H ...`` (under ``--follower-accel``): what previewing the leader's plan is worth to a causal follower.
At every step each follower re-solves the floor's problem over the next ``H`` desired positions only, from where it
is, and applies the first velocity (:func:`hhypidrl.accel_floor.receding_horizon_errors`; collisions off, the floor's
episodes). A horizon covering the episode reaches the floor; ``H = 1`` sees one step ahead, as the feed-forward does;
``--extrapolate M`` carries each window on for ``M`` steps at its last desired velocity.
Prints and writes ``bound.json`` and ``bound.md`` (and ``preview.png`` with ``--horizons``).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

from hhypidrl import cli
from hhypidrl.agents.escape import with_edge_escape
from hhypidrl.agents.leader import LEADER_KINDS, leader_and_limit
from hhypidrl.agents.min_time_leader import MinTimeLeader
from hhypidrl.config import ConfigError
from hhypidrl.envs import make_formation_env
from hhypidrl.follower_eval import evaluate
from hhypidrl.oracle import plan_residual
from hhypidrl.plotting.followers import fig_preview_horizon
from hhypidrl.oracle_residuals import OpenLoopResidual, PreviewResidual
from hhypidrl.runs import write_json
from hhypidrl.stats import mean_ci
from hhypidrl.tracking_floor import error_sum_bounds, floor_config, floor_episodes, per_episode_mean, receding_error_sums

PAPER = {"triangle": 0.191}
#: issue 19's bound on HM-DRL's AvgPosErr [m], drawn in ``preview.png``
HM_DRL_TARGET = 0.08
NO_PLAN_UNDER_ACCEL = ("part 3 (planned residual) skipped under --follower-accel: its follower simulation "
                       "(hhypidrl.oracle.simulate_hybrid_followers) has no acceleration limit")


def preview_rows(formation: str, args, leader) -> list[dict]:
    """FF + PD + :class:`PreviewResidual` at each ``--authority``, on the test episodes (collisions on)."""
    rows = []
    for scale in args.authority:
        env = make_formation_env(floor_config(formation, args.feasibility, args.max_accel, a_scaling=scale,
                                              ff_source=args.ff_source), num_envs=args.episodes, leader_policy=leader)
        s, _ = evaluate(lambda b: env, args.episodes, policy=PreviewResidual(env), seed=args.seed,
                        chunk=args.episodes)
        rows.append({"a_scaling": scale, **{k: s[k] for k in ("avg_pos_err", "avg_pos_err_ci95", "avg_dist_err",
                                                             "success_rate")}})
        print(f"{formation:8s} FF + PD + preview residual, a_scaling {scale:g}: AvgPosErr {s['avg_pos_err']:.3f}, "
              f"AvgDistErr {s['avg_dist_err']:.3f}, success {100 * s['success_rate']:.1f} %", flush=True)
    return rows


def planned_row(formation: str, ep: dict, args, leader) -> dict:
    """Part 3: plan the open-loop residual at ``a_scaling = 1`` on these episodes, replay it in the env."""
    cfg = floor_config(formation, args.feasibility, ff_source=args.ff_source)
    t0 = time.perf_counter()
    actions, simulated = plan_residual(ep["start"], ep["leader_path"], ep["valid"], ep["offsets"], cfg.world.dt,
                                       cfg.control, cfg.follower, iters=args.plan_iters)
    wall = time.perf_counter() - t0
    env = make_formation_env(cfg, num_envs=args.episodes, leader_policy=leader)
    s, _ = evaluate(lambda b: env, args.episodes, policy=OpenLoopResidual(actions), seed=args.seed, chunk=args.episodes)
    print(f"{formation:8s} FF + PD + planned open-loop residual (a_scaling 1): AvgPosErr {s['avg_pos_err']:.3f} in the "
          f"env ({float(simulated.mean()):.3f} simulated), success {100 * s['success_rate']:.1f} % ({wall:.0f} s)",
          flush=True)
    return {"a_scaling": cfg.control.a_scaling, "iters": args.plan_iters, "plan_wall_s": wall,
            "simulated_avg_pos_err": float(simulated.mean()),
            **{k: s[k] for k in ("avg_pos_err", "avg_pos_err_ci95", "avg_dist_err", "success_rate", "collided_rate")}}


def test_leader(formation: str, args):
    """The leader of the test episodes and the limit it drives under: ``--leader`` (with ``--accel-leader`` the one
    shipped for ``--follower-accel``), or ``--leader-checkpoint`` planning for ``--follower-accel``; with
    ``--leader-table`` the min-time leader of that table instead of the policy; with ``--leader-escape`` the scripted
    edge escape and the axis fallback on top."""
    accel = args.follower_accel if args.accel_leader or args.leader_checkpoint is not None else None
    leader, feasibility, note = leader_and_limit(args.leader, args.leader_checkpoint, formation, accel)
    if note:
        print(note)
    try:
        feasibility = cli.with_accel_margins(args, feasibility)
    except ConfigError as e:
        raise SystemExit(f"error: {e}")
    cfg = floor_config(formation, feasibility) if args.leader_table is not None or args.leader_escape else None
    if args.leader_table is not None:
        try:
            leader = MinTimeLeader.from_file(args.leader_table, feasibility, cfg.leader, cfg.world,
                                             walls=cli.wall_shield(args), beam=cli.beam_plan(args))
        except ValueError as e:
            raise SystemExit(f"error: --leader-table {e}")
    if args.leader_escape:
        leader, feasibility = with_edge_escape(leader, cfg.world, cfg.leader, feasibility)
    return leader, feasibility


def bound(formation: str, args) -> dict:
    leader, args.feasibility = test_leader(formation, args)
    ep = floor_episodes(floor_config(formation, args.feasibility, args.max_accel, ff_source=args.ff_source),
                        args.episodes, args.seed, leader)
    timings = {}
    b = error_sum_bounds(ep, iters=args.iters, timings=timings)
    wall = timings["speed_s"]
    per_episode = {k: per_episode_mean(v, ep["valid"]) for k, v in b.items()}
    per_episode["ff_pd"] = (ep["pos_err"].double() * ep["valid"]).sum(-1) / ep["valid"].sum(-1)
    row = {"formation": formation, "leader": args.leader, "feasibility": args.feasibility.to_dict(),
           "leader_checkpoint": None if args.leader_checkpoint is None else str(args.leader_checkpoint),
           "leader_escape": args.leader_escape,
           "leader_table": None if args.leader_table is None else str(args.leader_table),
           "leader_walls": None if args.walls is None else cli.wall_shield(args).to_dict(),
           "leader_beam": None if args.beam is None else cli.beam_plan(args).to_dict(),
           "ff_source": args.ff_source, "episodes": args.episodes, "seed": args.seed, "iters": args.iters,
           "solve_wall_s": wall, "step_limit_m": ep["step"], "paper_avg_pos_err": PAPER.get(formation)}
    for k, v in per_episode.items():
        row[k], row[k + "_ci95"] = mean_ci(v)
    row["gap_max"] = float((b["upper"] - b["lower"]).max())
    row["share_of_episodes_lower_above_paper"] = (float((per_episode["lower"] > PAPER[formation]).double().mean())
                                                  if formation in PAPER else None)
    row["follower_accel"] = args.follower_accel
    print(f"{formation:8s} AvgPosErr: lower bound {row['lower']:.4f}, upper {row['upper']:.4f}, greedy "
          f"{row['greedy']:.3f}, FF + PD {row['ff_pd']:.3f} ({wall:.1f} s)", flush=True)
    if args.follower_accel is not None:
        row["accel_solve_wall_s"] = timings["accel_s"]
        row["accel_gap_max"] = float((b["accel_upper"] - b["accel_lower"]).max())
        print(f"{formation:8s} under a_f = {args.follower_accel:g} m/s^2: lower bound {row['accel_lower']:.4f}, upper "
              f"{row['accel_upper']:.4f} (SOCP, {row['accel_solve_wall_s']:.1f} s)", flush=True)
    row["receding"] = []
    for h in args.horizons:
        t0 = time.perf_counter()
        sums = per_episode_mean(receding_error_sums(ep, h, args.extrapolate), ep["valid"])
        q = {"horizon": h, "extrapolate": args.extrapolate, "solve_wall_s": time.perf_counter() - t0}
        q["avg_pos_err"], q["avg_pos_err_ci95"] = mean_ci(sums)
        row["receding"].append(q)
        print(f"{formation:8s} previewing {h} steps (+ {args.extrapolate} extrapolated; receding horizon, collisions "
              f"off): AvgPosErr {q['avg_pos_err']:.4f} ± {q['avg_pos_err_ci95']:.4f} ({q['solve_wall_s']:.0f} s)",
              flush=True)
    row["preview"] = preview_rows(formation, args, leader)
    row["planned"] = None
    if args.plan_iters > 0 and args.follower_accel is not None:
        row["planned_skipped"] = NO_PLAN_UNDER_ACCEL
        print(f"{formation:8s} {NO_PLAN_UNDER_ACCEL}", flush=True)
    elif args.plan_iters > 0:
        row["planned"] = planned_row(formation, ep, args, leader)
    return row


def markdown(rows: list[dict], command: str) -> str:
    accel = rows[0].get("follower_accel") if rows else None
    limit = (f" Followers limited to a_f = {accel:g} m/s² (FollowerConfig.max_accel) in every rollout: FF + PD, its "
             "episodes and the preview residual." if accel is not None else "")
    who = ""
    if rows:
        r = rows[0]
        who = r["leader"] + (f" ({r['leader_checkpoint']})" if r.get("leader_checkpoint") else "") + \
            (" with the edge escape" if r.get("leader_escape") else "")
    lines = [f"Command: `{command}`; test episodes, leader {who}, deterministic, "
             f"nominal; FF + PD with the {rows[0]['ff_source'] if rows else ''} feed-forward. AvgPosErr [m].{limit}",
             "",
             "| formation | episodes (seed) | lowest possible: certified lower bound | reached by a path "
             "(upper bound) | greedy pursuit at v_f,max | FF + PD (same rollout, collisions off) | paper HM-DRL "
             "| solve |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        paper = f"{r['paper_avg_pos_err']:.3f}" if r["paper_avg_pos_err"] is not None else "—"
        lines.append(f"| {r['formation']} | {r['episodes']} ({r['seed']}) | {r['lower']:.4f} | {r['upper']:.4f} | "
                     f"{r['greedy']:.3f} | {r['ff_pd']:.3f} ± {r['ff_pd_ci95']:.3f} | {paper} | "
                     f"{r['iters']} iterations, {r['solve_wall_s']:.0f} s |")
    if accel is not None:
        lines += ["", f"Under the acceleration limit a_f = {accel:g} m/s² as well (followers from rest; "
                  "hhypidrl.accel_floor: one SOCP per follower, Clarabel; lower bound by weak duality from its "
                  "multipliers, upper bound an exactly feasible path), on the same episodes:", "",
                  "| formation | lowest possible under a_f: certified lower bound | reached by a path (upper bound) "
                  "| speed-only floor (lower bound, above) | FF + PD under a_f | largest gap per follower [m] "
                  "| solve |",
                  "|---|---|---|---|---|---|---|"]
        for r in rows:
            lines.append(f"| {r['formation']} | {r['accel_lower']:.4f} | {r['accel_upper']:.4f} | {r['lower']:.4f} | "
                         f"{r['ff_pd']:.3f} ± {r['ff_pd_ci95']:.3f} | {r['accel_gap_max']:.1e} | "
                         f"{r['accel_solve_wall_s']:.0f} s |")
    receding = [r for r in rows if r.get("receding")]
    if receding:
        lines += ["", "The follower that previews the next H desired positions and re-solves the floor's problem over "
                  "them at every step (receding horizon, collisions off, the same episodes):", "",
                  "| formation | H [steps] | extrapolated [steps] | AvgPosErr [m] | floor (upper bound) | solve |",
                  "|---|---|---|---|---|---|"]
        for r in receding:
            for q in r["receding"]:
                lines.append(f"| {r['formation']} | {q['horizon']} | {q['extrapolate']} | {q['avg_pos_err']:.4f} ± "
                             f"{q['avg_pos_err_ci95']:.4f} | {r['accel_upper']:.4f} | {q['solve_wall_s']:.0f} s |")
    lines += ["", "FF + PD + preview residual (knows the leader's next move; deadbeat within its authority), "
              "tested like every controller" + (" (under the acceleration limit, which clips its deadbeat request: "
                                                "a controller, no longer a one-step oracle):" if accel is not None
                                                else ":"), "",
              "| formation | a_scaling [m/s] | AvgPosErr [m] | AvgDistErr [m] | success [%] |", "|---|---|---|---|---|"]
    for r in rows:
        for q in r["preview"]:
            lines.append(f"| {r['formation']} | {q['a_scaling']:g} | {q['avg_pos_err']:.3f} ± {q['avg_pos_err_ci95']:.3f} "
                         f"| {q['avg_dist_err']:.3f} | {100 * q['success_rate']:.1f} |")
    planned = [r for r in rows if r["planned"]]
    if planned:
        lines += ["", "FF + PD + planned open-loop residual at a_scaling = 1 m/s (knows the leader's whole path; "
                  "optimised per episode, replayed in the env):", "",
                  "| formation | AvgPosErr [m], env | simulated | AvgDistErr [m] | success [%] | plan |",
                  "|---|---|---|---|---|---|"]
        for r in planned:
            q = r["planned"]
            lines.append(f"| {r['formation']} | {q['avg_pos_err']:.3f} ± {q['avg_pos_err_ci95']:.3f} | "
                         f"{q['simulated_avg_pos_err']:.3f} | {q['avg_dist_err']:.3f} | {100 * q['success_rate']:.1f} | "
                         f"{q['iters']} Adam steps, {q['plan_wall_s']:.0f} s |")
    skipped = {r["planned_skipped"] for r in rows if r.get("planned_skipped")}
    lines += ["", *sorted(skipped)] if skipped else []
    return "\n".join(lines) + "\n"


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--formations", nargs="+", default=["triangle", "line"])
    p.add_argument("--episodes", type=cli.episodes_type, default=200)
    p.add_argument("--seed", type=cli.seed_type, default=0)
    p.add_argument("--leader", choices=LEADER_KINDS, default="shipped",
                   help="the leader of the test episodes; formation-aware: the one shipped for each formation, "
                        "under the limit it was trained with")
    p.add_argument("--ff-source", choices=("backward", "intent"), default="backward",
                   help="the feed-forward of the FF + PD and of the oracle residuals on top of it: the paper's "
                        "backward differences or the leader's commanded step (intent)")
    p.add_argument("--iters", type=cli.int_in(1, 10**7), default=4000, help="primal-dual iterations")
    p.add_argument("--authority", type=cli.float_in(0.0, 1e6), nargs="*", default=[1.0, 2.0, 100.0],
                   help="a_scaling [m/s] of the preview-residual rows (1 = the paper's)")
    p.add_argument("--plan-iters", type=cli.int_in(0, 10**7), default=150, help="Adam steps of the planned residual (0: skip part 3)")
    p.add_argument("--follower-accel", type=cli.float_in(0.0, 1000.0, lo_open=True), default=None, metavar="A",
                   help="follower acceleration limit a_f [m/s^2] in every rollout, and the floor under it beside the "
                        "speed-only one (default: off, the paper's instant velocity; part 3 is skipped under it)")
    p.add_argument("--horizons", type=cli.int_in(1, 300), nargs="+", default=[], metavar="H",
                   help="with --follower-accel: also the follower that previews the next H desired positions and "
                        "re-solves the floor's problem over them at every step (hhypidrl.accel_floor."
                        "receding_horizon_errors), on the floor's episodes; one SOCP per follower and step")
    p.add_argument("--extrapolate", type=cli.int_in(0, 300), default=0, metavar="M",
                   help="with --horizons: M steps more beyond each preview at its last desired velocity (a short "
                        "window without them overshoots its end)")
    p.add_argument("--accel-leader", action="store_true",
                   help="with --leader formation-aware --follower-accel A: the leader trained under the acceleration "
                        "limit too (assets/leader_<formation>_a<A>.pt), instead of the speed-limited one")
    p.add_argument("--leader-checkpoint", type=cli.input_path, default=None,
                   help="the policy file of a learned --leader (shipped or formation-aware) instead of the one "
                        "shipped; trained under another follower acceleration limit, it plans for --follower-accel's")
    p.add_argument("--leader-escape", action="store_true",
                   help="the leader drives with the scripted edge escape and the limit's axis fallback on top "
                        "(hhypidrl.agents.escape; a leader that observes an acceleration limit)")
    cli.add_accel_margin_flags(p)
    p.add_argument("--leader-table", type=cli.input_path, default=None, metavar="PT",
                   help="the leader drives by this min-time table (hhypidrl.agents.min_time_leader; solved by "
                        "recipes/min_time_leader.py --table for one formation) instead of its policy, under the same "
                        "limit")
    cli.add_wall_shield_flags(p)
    cli.add_beam_plan_flags(p)
    p.add_argument("--threads", type=cli.threads_type, default=1)
    p.add_argument("--out", type=cli.output_dir, default=None)
    args = p.parse_args(argv)
    if args.episodes < 1 or args.iters < 1 or args.plan_iters < 0:
        raise SystemExit("error: --episodes and --iters must be >= 1, --plan-iters >= 0")
    if args.accel_leader and (args.leader != "formation-aware" or args.follower_accel is None):
        raise SystemExit("error: --accel-leader needs --leader formation-aware and --follower-accel")
    if args.leader_checkpoint is not None and (args.accel_leader or args.leader not in ("shipped", "formation-aware")):
        raise SystemExit("error: --leader-checkpoint replaces the shipped file of a learned --leader (shipped or "
                         "formation-aware); it does not go with --accel-leader")
    if args.leader_table is not None and (len(args.formations) != 1 or args.follower_accel is None):
        raise SystemExit("error: --leader-table replaces the leader's policy for one formation under a follower "
                         "acceleration limit: give one --formations and --follower-accel")
    try:
        cli.wall_shield(args, "--leader-table")
        cli.beam_plan(args, "--leader-table")
    except ConfigError as e:
        raise SystemExit(f"error: {e}")
    if args.extrapolate and not args.horizons:
        raise SystemExit("error: --extrapolate carries the --horizons previews on: give --horizons")
    if args.horizons and args.follower_accel is None:
        raise SystemExit("error: --horizons previews the floor's problem under a follower acceleration limit: give "
                         "--follower-accel")
    args.max_accel = 0.0 if args.follower_accel is None else args.follower_accel
    torch.set_num_threads(args.threads)
    rows = [bound(f, args) for f in args.formations]
    if args.out is not None:
        command = "python recipes/tracking_bound.py " + " ".join(sys.argv[1:] if argv is None else argv)
        args.out.mkdir(parents=True, exist_ok=True)
        write_json({"command": command, "rows": rows}, args.out / "bound.json")
        (args.out / "bound.md").write_text(markdown(rows, command))
        if any(r["receding"] for r in rows):
            fig_preview_horizon(rows, args.out / "preview.png", err_target=HM_DRL_TARGET)
        print(f"wrote {args.out / 'bound.json'}, {args.out / 'bound.md'}")
    return rows


if __name__ == "__main__":
    cli.run(main)
