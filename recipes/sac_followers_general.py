"""Train the formation-general residual: one shared SAC + PER learner for every follower of random formations of
N = 2 … 6 (issue 21; docs/formations_any.md).

    python recipes/sac_followers_general.py --run-dir runs/general_s0                  # ~30 min on 1 CPU thread
    python recipes/sac_followers_general.py --run-dir runs/general_s1 --seed 1
    python recipes/sac_followers_general.py --run-dir runs/x --set disturbances='["nominal", "disturbed:0.5", "disturbed"]'
    python recipes/sac_followers_general.py --run-dir runs/y --set disturbances='["disturbed"]' \\
        --estimator kalman --observer on --leader-plan                # the link stack of docs/link.md
    python recipes/sac_followers_general.py --run-dir runs/z --follower-accel 3   # a_f = 3 m/s^2 (docs/acceleration.md)
    python recipes/sac_followers_general.py --run-dir runs/general_s0 --resume

The followers ride random formations of the ``train`` split (a new one per world and episode, from a pool per N)
behind the triangle's formation-aware leader under each world's own limit, on the formation-aware hierarchy's law
(intent feed-forward + PD; with ``--follower-accel`` the leaders shipped for that limit and the square-root law) with
the residual on top; the residual sees the formation-general observation
(``GeneralFollowerObservation``), the same 11 values for any N. Frames are follower transitions. ``best.pt`` (the best
validation on triangle, line and random validation formations) is then tested on 200 episodes from seed 0 on
triangle and line, paired against FF + PD, under the last disturbance of the mix (``final_eval.json``); ``recipes/formation_transfer.py
--followers-general RUN/best.pt`` tests it on every named and held-out formation.
"""
from __future__ import annotations

import argparse

import torch

from hhypidrl import cli
from hhypidrl.agents.followers import load_follower_policy
from hhypidrl.agents.leader import formation_aware_leader_for, make_leader_policy
from hhypidrl.config import (ConfigError, ControlConfig, FollowerConfig, FormationConfig, FormationEnvConfig,
                             scaled_disturbance)
from hhypidrl.config.base import parse_overrides, with_overrides
from hhypidrl.config.follower_sac import GeneralFollowerSACConfig
from hhypidrl.follower_eval import evaluate_with_ff_pd
from hhypidrl.plotting.transfer import fig_general_validation
from hhypidrl.runs import LOGGERS, write_json
from hhypidrl.training.general import GeneralFollowerTrainer


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run-dir", type=cli.output_dir, required=True)
    p.add_argument("--resume", action="store_true")
    p.add_argument("--seed", type=cli.seed_type, default=None, help="default: 0")
    p.add_argument("--device", type=cli.device_type, default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--set", nargs="*", action="extend", default=[], metavar="FIELD=VALUE",
                   help="override GeneralFollowerSACConfig fields")
    p.add_argument("--env-set", nargs="*", action="extend", default=[], metavar="PATH=VALUE",
                   help="override FormationEnvConfig fields by dotted path, e.g. control.kp=4")
    p.add_argument("--follower-accel", type=cli.follower_accel_type, default=None, metavar="A_F",
                   help=cli.FOLLOWER_ACCEL_HELP + "; the residual then sits on the square-root law")
    cli.add_link_flags(p)
    p.add_argument("--test-episodes", type=cli.episodes_type, default=200)
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--logger", choices=LOGGERS, default="csv")
    return p.parse_args(argv)


def base_env_config(link: dict | None = None, follower_accel: float | None = None) -> FormationEnvConfig:
    """The formation-aware hierarchy's env: the triangle leader's limit (applied to each world's own formation) and
    the intent feed-forward, with the link stack's ``ControlConfig`` fields ``link`` (``cli.link_fields``); the leader
    sampled while training, as for the specialists. With ``follower_accel`` the followers are limited to it, the
    leader's limit is the one of the triangle's leader shipped for it, and the feedback is the square-root law."""
    _, feasibility, _ = formation_aware_leader_for(FormationConfig(name="triangle"), follower_accel)
    control = ControlConfig(ff_source="intent", feedback="sqrt" if follower_accel else "pd", **(link or {}))
    return FormationEnvConfig(feasibility=feasibility, control=control, leader_deterministic=False,
                              follower=FollowerConfig(max_accel=follower_accel or 0.0))


def main(argv=None) -> dict:
    args = parse_args(argv)
    seed = 0 if args.seed is None else args.seed
    overrides = parse_overrides(args.set)
    train_cfg = GeneralFollowerSACConfig().replace(**overrides)
    link = cli.link_fields(args, scaled_disturbance(train_cfg.disturbances[-1]))
    env_cfg = with_overrides(base_env_config(link, args.follower_accel), parse_overrides(args.env_set))
    if not env_cfg.control.use_rl or env_cfg.control.a_scaling == 0:
        raise ConfigError("--env-set: control.use_rl = False or control.a_scaling = 0 leaves the learned residual out "
                          "of the law; this recipe would train a residual that is never applied")
    if args.resume:
        given = {"seed": args.seed} if args.seed is not None else {}
        if (args.env_set or args.estimator is not None or args.observer is not None or args.leader_plan
                or args.follower_accel is not None):
            given["env"] = env_cfg.to_dict()
        cli.refuse_resume_conflicts(args.run_dir, given, GeneralFollowerTrainer.BUDGET_FIELDS)
    trainer = GeneralFollowerTrainer(args.run_dir, train_cfg, env_cfg, seed=seed, device=args.device,
                                     resume=args.resume, progress=not args.no_progress, logger=args.logger)
    if args.resume and overrides:
        trainer.extend_budget(**overrides)
    result = trainer.run()
    print(f"trained {result['frames']} follower transitions, {result['episodes']} episodes, {result['updates']} "
          f"updates in {result['wall_s']:.0f} s, stopped by {result['stopped_by']}; best score {result['best_score']}")
    cli.warn_if_wall_capped(result, trainer.cfg.max_minutes, args.run_dir)
    policy = load_follower_policy(args.run_dir / "best.pt", device=args.device)
    report = {"train_wall_s": result["wall_s"], "train_cpu_s": result["cpu_s"], "updates": result["updates"],
              "frames": result["frames"], "stopped_by": result["stopped_by"], "seed": seed,
              "test_episodes": args.test_episodes, "test_seed": 0}
    for name in ("triangle", "line"):
        formation = FormationConfig(name=name)
        path, feasibility, _ = formation_aware_leader_for(formation, trainer.env_cfg.follower.max_accel or None)
        leader = make_leader_policy("formation-aware", path, args.device)
        cfg = trainer.env_cfg.replace(formation=formation, feasibility=feasibility, leader_deterministic=True,
                                      disturbance=scaled_disturbance(trainer.cfg.disturbances[-1]))
        summary, ref, paired, _ = evaluate_with_ff_pd(cfg, args.test_episodes, leader=leader, policy=policy, seed=0,
                                                      device=args.device)
        drop = ("per_episode",)
        report[name] = {"general": {k: v for k, v in summary.items() if k not in drop},
                        "ff+pd": {k: v for k, v in ref.items() if k not in drop},
                        "paired_vs_ff_pd": {k: list(v) for k, v in paired.items()}}
        d, h = paired["avg_pos_err"]
        print(f"{name:9s} {args.test_episodes} episodes seed 0 | general AvgPosErr {summary['avg_pos_err']:.4f} ± "
              f"{summary['avg_pos_err_ci95']:.4f} m, success {100 * summary['success_rate']:.1f} % | FF+PD "
              f"{ref['avg_pos_err']:.4f} m | paired {d:+.4f} ± {h:.4f} m")
    write_json(report, args.run_dir / "final_eval.json")
    fig = fig_general_validation(trainer.evals, args.run_dir / "figures" / "validation.png")
    trainer.log_figures([fig])
    print(f"run folder: {args.run_dir}")
    return report


if __name__ == "__main__":
    cli.run(main)
