"""Evaluate a leader policy on deterministic batched episodes (paper Table 3 analogue).

    python recipes/evaluate_leader.py                                   # the shipped checkpoint
    python recipes/evaluate_leader.py --checkpoint runs/x/best.pt --episodes 200 --seed 0 --json out.json
    python recipes/evaluate_leader.py --leader formation-aware --formation triangle --episodes 1000 --json out.json
    python recipes/evaluate_leader.py --leader paper --formation line       # the paper leader under the line's limit
    python recipes/evaluate_leader.py --leader formation-aware --formation triangle --follower-accel 3 --edge-starts 1
    python recipes/evaluate_leader.py --leader formation-aware --formation triangle --follower-accel 3 --escape

A checkpoint is evaluated under the feasibility limit it was trained with; ``--formation F`` with the paper
leader applies formation F's limit (``--kappa``) in ``AckermannNavEnv`` instead.

``--edge-starts S`` draws a share ``S`` of the starts edge-facing (``LeaderConfig.edge_start_share``: near the
spawn area's border, heading out, the target behind), a stress test of the hard starts. ``--escape`` drives the
leader with the scripted edge escape on top (:class:`hhypidrl.agents.escape.EdgeEscape`, default
``EdgeEscapeConfig``), for a leader that observes an acceleration limit. ``--axis-fallback`` (``auto``: on with
``--escape``, else the file's own) sets the limit's ``FeasibilityConfig.accel_axis_fallback``: without it the
escape's full-lock turn traps the policy that takes over.
"""
from __future__ import annotations

import argparse
import time

import torch

from hhypidrl import cli
from hhypidrl.agents.escape import escape_summary, with_edge_escape
from hhypidrl.agents.leader import (leader_checkpoint_path, load_leader_env_config, load_leader_policy,
                                     replan_for_accel)
from hhypidrl.config import (ESCAPE_TRIGGERS, ConfigError, EdgeEscapeConfig, FeasibilityConfig, FormationConfig,
                             LeaderEnvConfig, LeaderRewardConfig)
from hhypidrl.leader_eval import evaluate_leader, leader_episode_stats
from hhypidrl.plotting.leader import fig_test_trajectories
from hhypidrl.runs import write_json


def evaluation_feasibility(args, trained: FeasibilityConfig) -> FeasibilityConfig:
    """The limit the leader drives under: the one it was trained with, or, for the paper leader with
    ``--formation F``, formation F's (``--kappa``, ``--follower-accel``, keeping the checkpoint's ``observe``).
    A ``--checkpoint`` trained under another follower acceleration limit drives under ``--follower-accel``'s
    (a leader trained without one cannot: its observation lacks the limit's features)."""
    if args.leader != "paper" or args.formation is None:
        return replan_for_accel(trained, args.follower_accel, args.checkpoint)
    kappa = FeasibilityConfig().kappa if args.kappa is None else args.kappa
    return FeasibilityConfig(enabled=True, kappa=kappa, formation=FormationConfig(name=args.formation),
                             observe=trained.observe, follower_max_accel=args.follower_accel or 0.0)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--leader", choices=("paper", "formation-aware"), default="paper",
                   help="the shipped paper leader (assets/leader.pt) or the formation-aware leader shipped for "
                        "--formation (assets/leader_<formation>.pt), run under the limit it was trained with")
    p.add_argument("--formation", default=None,
                   help="formation whose feasibility limit the leader drives under (needed by formation-aware)")
    p.add_argument("--kappa", type=float, default=None,
                   help=f"margin of --formation's limit for the paper leader (default {FeasibilityConfig().kappa})")
    p.add_argument("--follower-accel", type=cli.follower_accel_type, default=None, metavar="A_F",
                   help="with --leader formation-aware: the leader shipped for this follower acceleration limit "
                        "[m/s^2] (assets/leader_<formation>_a<A_F>.pt), or --checkpoint's leader (trained under some "
                        "follower acceleration limit) driven under this one; with --leader paper --formation F: drive the "
                        "paper leader under F's acceleration limit too")
    p.add_argument("--checkpoint", type=cli.input_path, default=None, help="policy file (default: the --leader's shipped one)")
    p.add_argument("--edge-starts", type=cli.float_in(0.0, 1.0), default=0.0, metavar="SHARE",
                   help="share of the starts drawn edge-facing (LeaderConfig.edge_start_share; default 0 = uniform)")
    p.add_argument("--escape", action="store_true",
                   help="the scripted edge escape on top of the policy (a leader that observes an acceleration limit)")
    p.add_argument("--escape-zone", type=cli.float_in(0.0, 100.0, lo_open=True), default=None, metavar="M",
                   help="with --escape: the distance [m] to the nearest edge within which it acts (default "
                        "EdgeEscapeConfig.zone, 2.6)")
    p.add_argument("--escape-trigger", choices=ESCAPE_TRIGGERS, default=None,
                   help="with --escape: where it acts, within the zone of an edge heading out (zone, the default) or "
                        "where the policy's own rollout leaves the world (predict; EdgeEscapeConfig.trigger)")
    p.add_argument("--escape-horizon", type=cli.int_in(1, 1000), default=None, metavar="STEPS",
                   help="with --escape-trigger predict: the rollout's length (default EdgeEscapeConfig.horizon, 150)")
    p.add_argument("--axis-fallback", choices=("auto", "on", "off"), default="auto",
                   help="the acceleration limit's axis fallback (auto: on with --escape, else the leader file's own)")
    p.add_argument("--episodes", type=cli.episodes_type, default=200)
    p.add_argument("--seed", type=cli.seed_type, default=0)
    p.add_argument("--reward", choices=("paper", "potential"), default="paper",
                   help="reward used for the reported average reward (default: the paper's)")
    p.add_argument("--device", type=cli.device_type, default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--json", type=cli.json_file, default=None, help="write the summary here")
    p.add_argument("--figure", type=cli.figure_file, default=None, help="write a trajectory figure here (PNG)")
    args = p.parse_args(argv)
    if args.leader == "formation-aware" and args.formation is None and args.checkpoint is None:
        p.error("--leader formation-aware needs --formation (triangle, line, ...)")
    if args.kappa is not None and (args.leader != "paper" or args.formation is None):
        p.error("--kappa sets the limit for the paper leader: use it with --leader paper --formation F")
    if args.escape_zone is not None and not args.escape:
        p.error("--escape-zone sets the zone of --escape: give both")
    if args.escape_trigger is not None and not args.escape:
        p.error("--escape-trigger sets where --escape acts: give both")
    if args.escape_horizon is not None and args.escape_trigger != "predict":
        p.error("--escape-horizon is the rollout of --escape-trigger predict: give both")
    if args.escape_zone is not None and args.escape_trigger == "predict":
        p.error("--escape-zone is the zone rule's: --escape-trigger predict has no zone")
    if args.follower_accel is not None and args.formation is None:
        p.error("--follower-accel needs --formation (the formation whose slots it limits)")
    path = leader_checkpoint_path("shipped" if args.leader == "paper" else args.leader, args.checkpoint, args.formation,
                                  args.follower_accel if args.leader != "paper" else None)
    policy = load_leader_policy(path, device=args.device)
    trained = load_leader_env_config(path)
    config = LeaderEnvConfig(world=trained.world, robot=trained.robot.replace(edge_start_share=args.edge_starts),
                             reward=LeaderRewardConfig(mode=args.reward),
                             feasibility=evaluation_feasibility(args, trained.feasibility))
    feasibility = config.feasibility
    escape = EdgeEscapeConfig(**{k: v for k, v in (("zone", args.escape_zone), ("trigger", args.escape_trigger),
                                                    ("horizon", args.escape_horizon)) if v is not None})
    if args.escape:
        try:
            policy, feasibility = with_edge_escape(policy, config.world, config.robot, feasibility, escape)
        except ConfigError as e:
            p.error(f"--escape: {e} ({path} does not)")
    if args.axis_fallback != "auto":
        if not (feasibility.accel_enabled and feasibility.observe):
            p.error(f"--axis-fallback needs a leader that observes an acceleration limit ({path} does not)")
        feasibility = feasibility.replace(accel_axis_fallback=args.axis_fallback == "on")
    config = config.replace(feasibility=feasibility)
    t0 = time.perf_counter()
    summary, rollout = evaluate_leader(policy, episodes=args.episodes, seed=args.seed, config=config, device=args.device)
    summary["wall_s"] = time.perf_counter() - t0
    summary["checkpoint"] = str(path)
    summary.update(leader=args.leader, formation=config.feasibility.formation.name if config.feasibility.enabled
                   else None, feasibility=config.feasibility.to_dict())
    summary.update(seed=args.seed, edge_starts=args.edge_starts, **escape_summary(escape if args.escape else None))
    lo, hi = summary["success_rate_ci"]
    label = args.leader if args.checkpoint is None else "checkpoint"
    print(f"{summary['episodes']} episodes, seed {args.seed}, {summary['wall_s']:.1f} s, leader {label} ({path})")
    if config.feasibility.enabled:
        f = config.feasibility
        accel = f", slot acceleration <= {f.max_slot_accel:g} m/s^2" if f.accel_enabled else ""
        print(f"  feasibility limit: formation {f.formation.name}, kappa {f.kappa:g}, {f.gives_way} gives way{accel}")
        if f.follower_max_accel != trained.feasibility.follower_max_accel:
            print(f"  driven under a_f = {f.follower_max_accel:g} m/s^2; trained under "
                  f"{trained.feasibility.follower_max_accel:g} m/s^2")
    print(f"  average reward  {summary['avg_reward']:9.2f} ± {summary['avg_reward_ci']:.2f}   (paper Table 3: 1390.82)")
    print(f"  average steps   {summary['avg_steps']:9.2f} ± {summary['avg_steps_ci']:.2f}   (paper: 48.1)")
    print(f"  success rate    {100 * summary['success_rate']:8.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]   (paper: 100 %)")
    print(f"  steps on success {summary['avg_steps_success']:.2f} vs straight-line bound "
          f"{summary['avg_straight_line_steps_success']:.2f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        write_json(summary, args.json)
    if args.figure:
        fig_test_trajectories(rollout, leader_episode_stats(rollout, config), args.figure)
    return summary


if __name__ == "__main__":
    cli.run(main)
