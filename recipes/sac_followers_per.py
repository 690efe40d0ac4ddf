"""Train the HM-DRL residual: one SAC + prioritised-replay learner per follower (paper Algorithm 1).

    python recipes/sac_followers_per.py                          # quick preset, triangle, 220 544 frames: ~10 min
    python recipes/sac_followers_per.py --preset paper           # Table 5 values, 10 000 episodes
    python recipes/sac_followers_per.py --formation line --run-dir runs/f_line
    python recipes/sac_followers_per.py --disturbance disturbed    # train and test under docs/disturbances.md's mix
    python recipes/sac_followers_per.py --run-dir runs/x --resume
    python recipes/sac_followers_per.py --set learner=list       # the followers' learners one after the other
    python recipes/sac_followers_per.py --leader formation-aware --follower-accel 3   # issue 19: a_f = 3 m/s^2
    python recipes/sac_followers_per.py --leader formation-aware --formation line --follower-accel 2 \\
        --leader-checkpoint hhypidrl/assets/leader_line_a3.pt      # behind the a_f = 3 leader, planning for 2
    python recipes/sac_followers_per.py --leader formation-aware --formation triangle --follower-accel 2 \\
        --leader-table runs/min_time/triangle_a2.pt                # behind the min-time leader
    python recipes/sac_followers_per.py --leader formation-aware --formation triangle --follower-accel 2 \\
        --kappa-accel 1 --hold-share 1 --leader-table T.pt         # its table solved for those margins
    python recipes/sac_followers_per.py --leader formation-aware --formation line --follower-accel 2 \\
        --leader-table T.pt --walls --beam 200                     # shielded, and each episode planned

The followers' learners are updated in one batched step by default (``learner=team``,
``BatchedFollowerTeam``); ``learner=list`` steps them one after the other (``FollowerTeam``): the same
update, and the same checkpoints, so a run folder of either resumes with the other.

With ``--beam`` the min-time leader plans every training episode as it starts (hhypidrl.min_time_plan): on this
2-core CPU about 0.7 s an episode at width 200 and 1.5 s at 1 000 on the line's 360-bearing table, so a 600-episode
run spends 7-15 minutes planning.

The leader is a frozen shipped policy: the paper's, or with ``--leader formation-aware`` the one trained
under --formation's feasibility limit (docs/hierarchy.md). After training, ``best.pt`` is evaluated on 200 test
episodes (seed 0) beside the FF + PD baseline on the same episodes, on the training formation and,
to test the paper's scalability claim, on the other of triangle / line; results go to
``final_eval.json`` and figures (Figs. 8-12, a GIF) to ``figures/``.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from hhypidrl import cli
from hhypidrl.agents.followers import load_follower_policy
from hhypidrl.agents.leader import leader_and_limit
from hhypidrl.agents.min_time_leader import MinTimeLeader
from hhypidrl.config import (DISTURBANCE_PRESETS, BeamPlanConfig, ConfigError, ControlConfig, FollowerConfig,
                             FormationConfig, FormationEnvConfig, WallShieldConfig, disturbance_preset)
from hhypidrl.config.base import parse_overrides, with_overrides
from hhypidrl.config.follower_sac import FOLLOWER_PRESETS
from hhypidrl.envs.factory import make_formation_env
from hhypidrl.follower_eval import controller_config, evaluate, formation_label, residual_mismatch, trained_accel
from hhypidrl.plotting.followers import follower_run_figures
from hhypidrl.plotting.formation import animate_formation, fig_formation_trajectory
from hhypidrl.runs import LOGGERS, write_json
from hhypidrl.training.followers import FollowerTrainer


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=sorted(FOLLOWER_PRESETS), default=None, help="default: quick")
    p.add_argument("--formation", default=None, help="named formation (default: triangle)")
    p.add_argument("--leader", choices=("shipped", "formation-aware"), default=None,
                   help="the frozen leader: the paper's (default) or the one shipped for --formation, trained with "
                        "its feasibility limit, which the env then applies (a resumed run keeps its leader)")
    p.add_argument("--leader-checkpoint", type=cli.input_path, default=None,
                   help="the frozen leader's policy file instead of the one shipped for --leader; one trained under "
                        "another follower acceleration limit plans for --follower-accel's (kept in the run folder's "
                        "leader.json for --resume)")
    p.add_argument("--leader-table", type=cli.input_path, default=None, metavar="PT",
                   help="drive by this min-time table (recipes/min_time_leader.py --table) instead of the learned "
                        "leader's policy, under that leader's limit (--leader formation-aware --follower-accel A; "
                        "kept in leader.json for --resume)")
    cli.add_wall_shield_flags(p)
    cli.add_beam_plan_flags(p)
    cli.add_accel_margin_flags(p)
    p.add_argument("--disturbance", choices=sorted(DISTURBANCE_PRESETS), default=None,
                   help="train and test under a disturbance preset (docs/disturbances.md; default: nominal)")
    p.add_argument("--follower-accel", type=cli.follower_accel_type, default=None, metavar="A_F",
                   help=cli.FOLLOWER_ACCEL_HELP + "; the residual then sits on --feedback")
    p.add_argument("--feedback", choices=("pd", "sqrt"), default=None,
                   help="the base law's feedback (default: sqrt with --follower-accel, else the paper's pd)")
    cli.add_link_flags(p)
    cli.add_gain_flags(p)
    p.add_argument("--run-dir", type=cli.output_dir, default=None, help="default runs/followers_<preset>_<formation>_s<seed>")
    p.add_argument("--resume", action="store_true")
    p.add_argument("--seed", type=cli.seed_type, default=None, help="default: 0")
    p.add_argument("--device", type=cli.device_type, default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--set", nargs="*", action="extend", default=[], metavar="FIELD=VALUE", help="override FollowerSACConfig fields")
    p.add_argument("--env-set", nargs="*", action="extend", default=[], metavar="PATH=VALUE",
                   help="override FormationEnvConfig fields by dotted path, e.g. control.ff_signs=paper control.kd=0")
    p.add_argument("--test-episodes", type=cli.episodes_type, default=200)
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--logger", choices=LOGGERS, default="csv",
                   help="csv: logs/scalars/*.csv; tensorboard: also TensorBoard events (same scalars, figures)")
    return p.parse_args(argv)


#: the run folder's record of ``--leader-checkpoint`` and ``--leader-table``, read back by ``--resume``
LEADER_FILE = "leader.json"
LEADER_FLAGS = {"checkpoint": "--leader-checkpoint", "table": "--leader-table"}


#: the min-time leader's options that leader.json keeps as numbers (flag, type, what is behind a run without it): the
#: wall shield's margin [m], the beam's width
LEADER_NUMBERS = {"walls": ("--walls", (int, float), "an unshielded leader"),
                  "beam": ("--beam", (int,), "a leader without plans")}


def leader_files(args, run_dir: Path) -> dict:
    """The leader's policy file, min-time table, the table leader's wall margin and beam width (``{"checkpoint",
    "table", "walls", "beam"}``, ``None`` where not given): the flags', or on ``--resume`` the run's own
    (``leader.json``), which it keeps: a flag naming another is refused."""
    given = {key: getattr(args, flag[2:].replace("-", "_")) for key, flag in LEADER_FLAGS.items()}
    numbers = {key: getattr(args, key) for key in LEADER_NUMBERS}
    record = run_dir / LEADER_FILE
    if not args.resume or not (record.exists() or (run_dir / "config.json").exists()):
        return given | numbers
    saved = json.loads(record.read_text()) if record.exists() else {}
    kept = {key: None if saved.get(key) is None else Path(saved[key]) for key in LEADER_FLAGS}
    for key, (flag, types, without) in LEADER_NUMBERS.items():
        value = saved.get(key)
        if value is not None and (isinstance(value, bool) or not isinstance(value, types)):
            kind = "an integer" if types == (int,) else "a number"
            raise ConfigError(f"{record}: its {key} must be {kind} ({flag}), got {value!r}")
        if numbers[key] is not None and numbers[key] != value:
            raise ConfigError(f"{flag} {numbers[key]:g}: {run_dir} was trained behind "
                              f"{without if value is None else f'{flag} {value:g}'}; a resumed run keeps its leader")
        kept[key] = value
    for key, flag in LEADER_FLAGS.items():
        if given[key] is not None and (kept[key] is None or given[key].resolve() != kept[key].resolve()):
            behind = kept[key] or ("its --leader's shipped file" if key == "checkpoint" else "its leader's policy")
            raise ConfigError(f"{flag} {given[key]}: {run_dir} was trained behind {behind}; a resumed run keeps its "
                              "leader")
    return kept

#: the ``FormationEnvConfig`` fields each flag sets: an ``--env-set`` that changes one of them contradicts the flag
FLAG_FIELDS = {"--formation": ("formation.name", "formation.offsets"), "--feedback": ("control.feedback",),
               "--follower-accel": ("follower.max_accel",), "--leader": ("feasibility.enabled",),
               "--estimator": ("control.leader_estimator",), "--observer": ("control.disturbance_observer",),
               "--leader-plan": ("control.leader_plan",), "--gains": ("control.kp", "control.kd"),
               "--kappa-accel": ("feasibility.kappa_accel",), "--hold-share": ("feasibility.accel_hold_share",)}


def _given(args, key: str) -> str:
    """The ``--env-set`` pair the user typed for ``key`` (``key`` itself if none)."""
    return next((pair for pair in args.env_set if pair.partition("=")[0] == key), key)


def _get(cfg, dotted: str):
    for part in dotted.split("."):
        cfg = getattr(cfg, part)
    return cfg


def refuse_env_set_conflicts(args, base: FormationEnvConfig, env_cfg: FormationEnvConfig, overrides: dict) -> None:
    """An ``--env-set`` that changes what an explicitly given flag set (``--feedback sqrt --env-set
    control.feedback=pd``) is refused naming both: one of them would be silently dropped."""
    for flag, fields in FLAG_FIELDS.items():
        value = getattr(args, flag[2:].replace("-", "_"))
        if value is None or value is False:
            continue
        for key in overrides:
            for f in fields:
                if (key == f or f.startswith(key + ".")) and _get(env_cfg, f) != _get(base, f):
                    shown = "" if value is True else f" {value}"
                    given = _given(args, key)
                    raise ConfigError(f"--env-set {given} contradicts {flag}{shown} (which sets {f} = "
                                      f"{_get(base, f)!r}); give the setting once")


def test_on(env_cfg: FormationEnvConfig, policy, leader, episodes: int, device) -> dict:
    """HM-DRL and FF + PD on the same ``episodes`` test episodes (seed 0)."""
    out = {}
    for name, control, pol in (("hm-drl", env_cfg.control, policy),
                               ("ff+pd", controller_config("ff+pd", env_cfg.control), None)):
        cfg = env_cfg.replace(control=control, leader_deterministic=True)
        summary, traj = evaluate(lambda b: make_formation_env(cfg, num_envs=b, device=device, leader_policy=leader),
                                 episodes, policy=pol, seed=0)
        out[name] = {"summary": summary, "trajectory": traj}
    return out


def main(argv=None) -> dict:
    args = parse_args(argv)
    preset, formation = args.preset or "quick", args.formation or "triangle"
    seed = 0 if args.seed is None else args.seed
    run_dir = args.run_dir or Path("runs") / f"followers_{preset}_{formation}_s{seed}"
    overrides = parse_overrides(args.set)
    train_cfg = FOLLOWER_PRESETS[preset].replace(**overrides)
    leader_kind, accel = args.leader or "shipped", args.follower_accel
    margins_given = args.kappa_accel is not None or args.hold_share is not None
    files = leader_files(args, run_dir)
    leader_file = files["checkpoint"]
    if args.resume and (run_dir / "config.json").exists():          # the run's own leader, formation, limit
        saved = json.loads((run_dir / "config.json").read_text())["env"]
        formation = args.formation or saved.get("formation", {}).get("name", formation)
        if args.leader is None:
            leader_kind = "formation-aware" if saved.get("feasibility", {}).get("enabled") else "shipped"
        if accel is None:
            accel = trained_accel(saved)
        kept = saved.get("feasibility", {})
        if kept.get("follower_max_accel"):                           # the run's own margins, unless given
            args.kappa_accel = kept["kappa_accel"] if args.kappa_accel is None else args.kappa_accel
            args.hold_share = kept["accel_hold_share"] if args.hold_share is None else args.hold_share
    if args.feedback == "sqrt" and accel is None:
        raise ConfigError("--feedback sqrt plans with the followers' acceleration limit: give --follower-accel")
    disturbance = disturbance_preset(args.disturbance or "nominal")
    leader, limit, note = leader_and_limit(leader_kind, leader_file, formation, accel, args.device)
    if note:
        print(note)
    base = FormationEnvConfig(formation=FormationConfig(name=formation), leader_deterministic=False,
                              feasibility=cli.with_accel_margins(args, limit),
                              disturbance=disturbance,
                              follower=FollowerConfig(max_accel=accel or 0.0),
                              control=ControlConfig(feedback=args.feedback or ("sqrt" if accel else "pd"),
                                                    **cli.link_fields(args, disturbance),
                                                    **cli.gain_fields(args, FormationEnvConfig().world.dt)))
    env_overrides = parse_overrides(args.env_set)
    env_cfg = with_overrides(base, env_overrides)
    refuse_env_set_conflicts(args, base, env_cfg, env_overrides)
    for key in cli.TABLE_OPTIONS:
        if files[key] is not None:
            cli.needs_table(key, files["table"], "--leader-table")
    if files["table"] is not None:
        walls = None if files["walls"] is None else WallShieldConfig(margin=float(files["walls"]))
        beam = None if files["beam"] is None else BeamPlanConfig(width=files["beam"], replan=True)
        try:
            leader = MinTimeLeader.from_file(files["table"], env_cfg.feasibility, env_cfg.leader, env_cfg.world,
                                             walls=walls, beam=beam)
        except ValueError as e:
            raise ConfigError(f"--leader-table {e}") from None
    for key, off, what in (("control.use_rl", not env_cfg.control.use_rl,
                            "ControlConfig.use_rl = False leaves the learned residual v_rl out of the control law"),
                           ("control.a_scaling", env_cfg.control.a_scaling == 0,
                            "ControlConfig.a_scaling = 0 scales the learned residual v_rl to zero")):
        if off:
            given = _given(args, key)
            raise ConfigError(f"--env-set {given}: {what}, so this recipe would train a residual that is never "
                              "applied (a no-learning controller needs no training: recipes/evaluate_followers.py "
                              "--controller)")
    if args.resume:
        given = {"seed": args.seed} if args.seed is not None else {}
        if args.preset is not None:
            given["train"] = train_cfg.to_dict()
        if (args.formation is not None or args.env_set or args.disturbance is not None
                or args.follower_accel is not None
                or args.estimator is not None or args.observer is not None or args.leader_plan
                or args.gains is not None or margins_given):
            given["env"] = env_cfg.to_dict()
        cli.refuse_resume_conflicts(run_dir, given, FollowerTrainer.BUDGET_FIELDS)
    trainer = FollowerTrainer(run_dir, train_cfg, env_cfg, seed=seed, device=args.device, resume=args.resume,
                              progress=not args.no_progress, logger=args.logger, leader_policy=leader)
    if any(v is not None for v in files.values()) and not args.resume:
        write_json({k: v if k in LEADER_NUMBERS else str(v) for k, v in files.items() if v is not None},
                   run_dir / LEADER_FILE)
    if args.resume and overrides:
        trainer.extend_budget(**overrides)
    result = trainer.run()
    print(f"trained {result['frames']} frames, {result['episodes']} episodes, {result['updates']} updates per "
          f"follower in {result['wall_s']:.0f} s, stopped by {result['stopped_by']}; best eval score "
          f"{result['best_score']}")
    cli.warn_if_wall_capped(result, trainer.cfg.max_minutes, run_dir)
    policy = load_follower_policy(run_dir / "best.pt", device=args.device)
    report = {"train_wall_s": result["wall_s"], "train_cpu_s": result["cpu_s"], "updates": result["updates"], "frames": result["frames"],
              "stopped_by": result["stopped_by"]}
    fig_dir = run_dir / "figures"
    trained = trainer.env_cfg.formation
    trained_on = formation_label(trained.to_dict())
    tests = {trained_on: trainer.env_cfg}
    for name in ("triangle", "line") if leader_kind == "shipped" else ():  # scalability test: same N, same leader
        cfg = trainer.env_cfg.replace(formation=FormationConfig(name=name))
        if name not in tests and trained.offsets == () and residual_mismatch(trainer.env_cfg.to_dict(), cfg) is None:
            tests[name] = cfg
    for k, (name, cfg) in enumerate(tests.items()):
        res = test_on(cfg, policy, leader, args.test_episodes, args.device)
        report[name] = {c: r["summary"] for c, r in res.items()}
        traj = res["hm-drl"]["trajectory"]
        slug = "custom" if trained.offsets and name == trained_on else name
        fig_formation_trajectory(traj, fig_dir / f"fig{11 + k}_test_{slug}.png",
                                 title=f"HM-DRL ({trained_on}-trained) on {name}: test episode 0")
        if name == trained_on:
            animate_formation(traj, fig_dir / f"test_{slug}.gif", title=f"HM-DRL on {name}")
        h, b = report[name]["hm-drl"], report[name]["ff+pd"]
        print(f"{name:9s} {args.test_episodes} episodes seed 0 | HM-DRL AvgPosErr {h['avg_pos_err']:.3f} ± "
              f"{h['avg_pos_err_ci95']:.3f} m, AvgDistErr {h['avg_dist_err']:.3f} m, success "
              f"{100 * h['success_rate']:.1f} % | FF+PD {b['avg_pos_err']:.3f} ± {b['avg_pos_err_ci95']:.3f} m, "
              f"{b['avg_dist_err']:.3f} m, {100 * b['success_rate']:.1f} %")
    write_json(report, run_dir / "final_eval.json")
    follower_run_figures(run_dir, trainer.evals, trainer.n_followers)
    trainer.log_figures(sorted(fig_dir.glob("*.png")))
    print(f"run folder: {run_dir}")
    return report


if __name__ == "__main__":
    cli.run(main)
