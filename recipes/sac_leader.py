"""Train the Ackermann leader with SAC (paper §IV-A, Table 1), evaluate it, write its figures.

    python recipes/sac_leader.py                       # quick preset: ~4 min on a 2-core CPU
    python recipes/sac_leader.py --preset paper        # Table 1 values, 50 000 episodes
    python recipes/sac_leader.py --reward potential    # potential-based shaping (no loitering)
    python recipes/sac_leader.py --run-dir runs/x --resume
    python recipes/sac_leader.py --formation triangle --kappa 0.9   # formation-aware leader (issue 12)
    python recipes/sac_leader.py --formation '{"offsets": [[-2, 0], [-4, 1]]}' --observe-limit
    python recipes/sac_leader.py --formation triangle --follower-accel 3 --observe-limit   # issue 19

``--formation`` puts the formation-feasibility limit in the loop (``FeasibilityConfig``, applied by the
leader env's ``LeaderFeasibility`` transform in training, evaluation and the final test): every slot of the
formation stays at most ``kappa v_f,max`` fast; ``--observe-limit`` also shows the policy its steering angle
and the feasible steering interval (``observation [B, 11]``). ``--follower-accel A`` adds the acceleration limit
(:mod:`hhypidrl.accel_feasibility`): no slot asks more than ``kappa_accel A`` of its follower, and with
``--observe-limit`` the policy also sees the room the limit leaves its next steering angle and speed
(``observation [B, 15]``).

The quick preset's budget is frames (160 000 at most) and stops early once validation success is
>= 99 % on 3 consecutive evaluations, so a seed gives the same leader on a busy machine as on a quiet
one, only later; its 30-minute wall cap is a safety net that is reported when it acts. Every run
folder holds config.json, logs/, checkpoint.json + ckpt/ (resume), best.pt (the policy kept by
evaluation), evals.pt, figures/ and final_eval.json (200 test episodes, seed 0). The exit code is 1
when the kept policy misses the validation target on the test episodes.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from hhypidrl import cli
from hhypidrl.agents.leader import load_leader_policy
from hhypidrl.config import (LEADER_PRESETS, ConfigError, FeasibilityConfig, FormationConfig, LeaderEnvConfig,
                             LeaderRewardConfig)
from hhypidrl.config.base import parse_overrides
from hhypidrl.leader_eval import evaluate_leader
from hhypidrl.plotting.leader import leader_run_figures
from hhypidrl.runs import LOGGERS, write_json
from hhypidrl.training.leader import LeaderTrainer


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=sorted(LEADER_PRESETS), default=None, help="default: quick")
    p.add_argument("--reward", choices=("paper", "potential"), default=None,
                   help="leader reward form (default: paper)")
    p.add_argument("--run-dir", type=cli.output_dir, default=None, help="run folder (default runs/leader_<preset>_<reward>_s<seed>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --run-dir from its last checkpoint "
                   "(--set may then change only max_frames, max_episodes, max_minutes, threads, keep_buffer, "
                   "stop_after_evals)")
    p.add_argument("--seed", type=cli.seed_type, default=None, help="default: 0")
    p.add_argument("--device", type=cli.device_type, default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--set", nargs="*", action="extend", default=[], metavar="FIELD=VALUE",
                   help="override LeaderSACConfig fields, e.g. --set max_frames=80000 num_envs=16")
    p.add_argument("--formation", default=None,
                   help="train formation-aware: a named formation (triangle, line, ...), a JSON object of "
                        "FormationConfig fields, or a JSON file (default: none, the paper's leader)")
    p.add_argument("--kappa", type=float, default=None,
                   help=f"margin: slot speeds <= kappa v_f,max (with --formation; default {FeasibilityConfig().kappa})")
    p.add_argument("--follower-max-speed", type=float, default=None,
                   help="v_f,max [m/s] (with --formation)")
    p.add_argument("--gives-way", choices=("speed", "steering"), default=None,
                   help="what yields when the policy's command is infeasible (with --formation)")
    p.add_argument("--follower-accel", type=cli.float_in(0.0, 1000.0, lo_open=True), default=None, metavar="A_F",
                   help="the followers' acceleration limit a_f [m/s^2] the leader must respect too (with --formation; "
                        "SPEC §13): no slot's velocity changes by more than --kappa-accel a_f dt per step")
    p.add_argument("--kappa-accel", type=cli.float_in(0.0, 1.0, lo_open=True), default=None,
                   help=f"margin of the acceleration limit (with --follower-accel; default {FeasibilityConfig().kappa_accel})")
    p.add_argument("--axis-fallback", action="store_true",
                   help="the acceleration limit's axis fallback (FeasibilityConfig.accel_axis_fallback; with "
                        "--follower-accel): frees the full-lock trap")
    p.add_argument("--observe-limit", action="store_true",
                   help="append [phi, phi_lo, phi_hi] / phi_max to the leader observation (with --formation)")
    p.add_argument("--test-episodes", type=cli.episodes_type, default=200)
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--logger", choices=LOGGERS, default="csv",
                   help="csv: logs/scalars/*.csv; tensorboard: also TensorBoard events (same scalars, figures)")
    return p.parse_args(argv)


def feasibility_from_args(args) -> FeasibilityConfig:
    """The limit the flags ask for (off without ``--formation``)."""
    for flag, on in (("--kappa-accel", args.kappa_accel is not None), ("--axis-fallback", args.axis_fallback)):
        if on and args.follower_accel is None:
            raise ConfigError(f"{flag} needs --follower-accel")
    flags = {"--kappa": "kappa", "--follower-max-speed": "follower_max_speed", "--gives-way": "gives_way",
             "--follower-accel": "follower_max_accel", "--kappa-accel": "kappa_accel"}
    given = {field: v for flag, field in flags.items() if (v := getattr(args, flag[2:].replace("-", "_"))) is not None}
    if args.formation is None:
        named = [flag for flag, field in flags.items() if field in given] + ["--observe-limit"] * args.observe_limit
        if named:
            raise ConfigError(f"{named[0]} needs --formation (it sets the formation's limit)")
        return FeasibilityConfig()
    return FeasibilityConfig(enabled=True, formation=FormationConfig.from_arg(args.formation),
                             observe=args.observe_limit, accel_axis_fallback=args.axis_fallback, **given)


def main(argv=None) -> dict:
    args = parse_args(argv)
    preset, reward, seed = args.preset or "quick", args.reward or "paper", 0 if args.seed is None else args.seed
    feasibility = feasibility_from_args(args)
    tag = ""
    if feasibility.enabled:
        f = feasibility.formation
        tag = f"_{'custom' if f.offsets else f.name}_k{feasibility.kappa:g}"
        if feasibility.accel_enabled:
            tag += f"_a{feasibility.follower_max_accel:g}"
    run_dir = args.run_dir or Path("runs") / f"leader_{preset}_{reward}{tag}_s{seed}"
    overrides = parse_overrides(args.set)
    train_cfg = LEADER_PRESETS[preset].replace(**overrides)
    env_cfg = LeaderEnvConfig(reward=LeaderRewardConfig(mode=reward, gamma=train_cfg.gamma), feasibility=feasibility)
    if args.resume:
        given = {"seed": args.seed} if args.seed is not None else {}
        if args.preset is not None or args.reward is not None:
            given.update(train=train_cfg.to_dict(), env=env_cfg.to_dict())
        elif args.formation is not None:
            given.update(env=env_cfg.to_dict())
        cli.refuse_resume_conflicts(run_dir, given, LeaderTrainer.BUDGET_FIELDS)
    trainer = LeaderTrainer(run_dir, train_cfg, env_cfg, seed=seed, device=args.device, resume=args.resume,
                            progress=not args.no_progress, logger=args.logger)
    if args.resume and overrides:
        trainer.extend_budget(**overrides)
    t0 = time.perf_counter()
    result = trainer.run()
    cfg = trainer.cfg
    print(f"trained {result['frames']} frames, {result['episodes']} episodes, {result['updates']} updates "
          f"in {result['wall_s']:.0f} s (this call {time.perf_counter() - t0:.0f} s), stopped by "
          f"{result['stopped_by']}; best eval score {result['best_score']}")
    cli.warn_if_wall_capped(result, cfg.max_minutes, run_dir)
    policy = load_leader_policy(run_dir / "best.pt", device=args.device)
    summary, _ = evaluate_leader(policy, episodes=args.test_episodes, seed=0, config=trainer.env_cfg,
                                 device=args.device)
    summary.update(train_wall_s=result["wall_s"], train_frames=result["frames"], train_updates=result["updates"],
                   stopped_by=result["stopped_by"], target_success=cfg.stop_success,
                   target_met=summary["success_rate"] >= cfg.stop_success)
    write_json(summary, run_dir / "final_eval.json")
    figs = leader_run_figures(run_dir, trainer.evals)
    trainer.log_figures(figs)
    print(f"best.pt on {summary['episodes']} test episodes (seed 0): success {100 * summary['success_rate']:.1f} % "
          f"{[round(100 * x, 1) for x in summary['success_rate_ci']]}, reward {summary['avg_reward']:.1f} "
          f"± {summary['avg_reward_ci']:.1f}, steps {summary['avg_steps']:.1f} ± {summary['avg_steps_ci']:.1f}")
    print(f"run folder: {run_dir} (figures: {', '.join(f.name for f in figs)})")
    if not summary["target_met"]:
        print(f"\nWARNING: the kept leader succeeds on {100 * summary['success_rate']:.1f} % of the test episodes, "
              f"below the {100 * cfg.stop_success:g} % target. Start a new run with a larger budget (--set "
              f"max_frames={2 * max(result['frames'], 1)}) or another --seed.\n")
    return summary


if __name__ == "__main__":
    cli.run(main)
