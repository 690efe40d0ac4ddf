"""Evaluate a formation controller on deterministic batched episodes (SPEC §8; paper Tables 6-7).

    python recipes/evaluate_followers.py --controller ff+pd --formation triangle --episodes 200 --seed 0 --json out/ffpd.json
    python recipes/evaluate_followers.py --controller pd --formation line --leader pursuit
    python recipes/evaluate_followers.py --controller ff+pd --formation line --kappa 0.9 --ff-source intent
    python recipes/evaluate_followers.py --controller ff+pd --formation line --leader formation-aware   # intent FF
    python recipes/evaluate_followers.py --controller hm-drl --followers runs/x/best.pt --disturbance disturbed --paired
    python recipes/evaluate_followers.py --controller hm-drl --formation triangle --leader formation-aware --follower-accel 3
    python recipes/evaluate_followers.py --controller ff+pd --formation triangle --leader formation-aware --gains deadbeat
    python recipes/evaluate_followers.py --formation '{"offsets": [[-2, 2], [-2, -2], [-4, 0]]}' --leader formation-aware --controller pd --paired
    python recipes/evaluate_followers.py --formation '{"offsets": [[-2, 2], [-2, -2], [-4, 0], [-5, 3]]}' --leader formation-aware --controller hm-drl --followers general --paired

Prints AvgPosErr, AvgDistErr and the success rate with 95 % intervals, writes them (keys
avg_pos_err, avg_dist_err, success_rate, episodes, ...) to --json, and writes a trajectory PNG and
a GIF of the first episode next to the JSON (or into --out).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from hhypidrl import cli
from hhypidrl.agents.followers import gains_tag, link_tag
from hhypidrl.agents.escape import with_edge_escape
from hhypidrl.agents.leader import (LEADER_KINDS, formation_aware_leader_for, formation_label, leader_and_limit,
                                   make_leader_policy)
from hhypidrl.agents.min_time_leader import MinTimeLeader
from hhypidrl.config import (DISTURBANCE_PRESETS, ESCAPE_TRIGGERS, ConfigError, ControlConfig, EdgeEscapeConfig,
                             FeasibilityConfig, FollowerConfig, FormationConfig, FormationEnvConfig, disturbance_preset)
from hhypidrl.envs import make_formation_env
from hhypidrl.follower_eval import (CONTROLLERS, accel_mismatch, controller_config, evaluate, evaluate_with_ff_pd,
                                   observation_of, trained_accel)
from hhypidrl.runs import write_json


def load_residual_policy(path: Path | None, formation: str, leader: str, device, disturbance: str = "nominal",
                         follower_accel: float | None = None, link: str = ""):
    """The trained follower residual: ``path`` (``--followers general``: the general one shipped for
    ``disturbance`` and the link stack ``link``, where there is one, else the nominal one), else the one shipped for ``formation`` behind ``leader`` (the
    paper leader's triangle residual for any formation of 3 followers; formation-aware leaders: their own, the one
    trained under ``disturbance`` where one is shipped; with ``follower_accel`` the one trained for that limit; with
    a link stack (``agents.followers.link_tag``) the one trained on it, which must be shipped)."""
    from hhypidrl.agents.followers import load_follower_policy, shipped_followers_path
    from hhypidrl.agents.general import resolve_general
    path = resolve_general(path, disturbance, link)
    if path is None:
        path = shipped_followers_path("triangle")
        if leader == "formation-aware":
            path = shipped_followers_path(formation, "formation-aware", disturbance, follower_accel, link)
            if not path.exists() and not follower_accel and not link:
                path = shipped_followers_path(formation, "formation-aware")
    if not Path(path).exists():
        raise SystemExit(f"error: --controller hm-drl needs trained follower checkpoints; {path} does not exist. "
                         "Train the residual with recipes/sac_followers_per.py or pass --followers PATH.")
    return load_follower_policy(path, device=device)


def resolve_leader(args) -> tuple:
    """The leader policy and the limit it drives under. ``--leader formation-aware`` without ``--leader-checkpoint``
    takes the leader shipped for ``--formation``, or for a formation without one (explicit offsets, or a name with
    none shipped) the triangle's under that formation's own limit, said in one line; else the limit the trained
    leader was trained with (none for the paper leader and the scripted ones). A ``--leader-checkpoint`` trained
    under another follower acceleration limit plans for ``--follower-accel``'s, said in one line
    (:func:`hhypidrl.agents.leader.leader_and_limit`)."""
    if args.leader == "formation-aware" and args.leader_checkpoint is None:
        path, trained, note = formation_aware_leader_for(args.formation, args.follower_accel)
        leader = make_leader_policy(args.leader, path, args.device)
    else:
        leader, trained, note = leader_and_limit(args.leader, args.leader_checkpoint, args.formation.name,
                                                 args.follower_accel, args.device)
    if note:
        print(note)
    return leader, trained


def feasibility_from_args(args, trained: FeasibilityConfig) -> FeasibilityConfig:
    """``--kappa``: the limit for this formation and follower speed limit (keeping the leader's ``observe``);
    without it, ``trained`` (:func:`resolve_leader`)."""
    if args.kappa is None:
        return trained
    return FeasibilityConfig(enabled=True, kappa=args.kappa, follower_max_speed=args.max_speed,
                             formation=args.formation, gives_way=args.gives_way or FeasibilityConfig().gives_way,
                             observe=trained.observe)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--controller", choices=sorted(CONTROLLERS), default="ff+pd")
    p.add_argument("--formation", type=cli.formation_type, default=FormationConfig(),
                   help="a named formation (triangle, line, square, ...), a JSON object of FormationConfig fields "
                        "('{\"offsets\": [[X1, Y1], ...]}') or the path of a JSON file holding one")
    p.add_argument("--episodes", type=cli.episodes_type, default=200)
    p.add_argument("--seed", type=cli.seed_type, default=0)
    p.add_argument("--leader", choices=LEADER_KINDS, default="shipped",
                   help="the shipped paper leader, the formation-aware leader shipped for --formation (trained "
                        "with its feasibility limit, which the env then applies), the SPEC §10 pursuit leader, or "
                        "the pursuit leader that slows while turning (reproduces SPEC §10's figures)")
    p.add_argument("--leader-checkpoint", type=cli.input_path, default=None,
                   help="the leader's policy file (--leader shipped or formation-aware; default: the shipped one)")
    p.add_argument("--followers", type=cli.followers_file, default=None,
                   help="follower checkpoint for hm-drl, or 'general' for the shipped formation-general residual (any "
                        "formation; default: the paper leader's triangle residual; with --leader formation-aware the "
                        "residual shipped for --formation behind that leader)")
    p.add_argument("--derivative", choices=("filtered", "raw"), default="filtered")
    p.add_argument("--ff-signs", choices=("derived", "paper"), default="derived")
    p.add_argument("--ff-centripetal-scale", type=cli.float_in(0.0, 2.0), default=ControlConfig().ff_centripetal_scale)
    p.add_argument("--kd", type=cli.float_in(0.0, 1e6), default=None,
                   help=f"derivative gain K_d (default {ControlConfig().kd:g}, the paper's)")
    cli.add_gain_flags(p)
    p.add_argument("--max-speed", type=cli.float_in(1e-3, 1e6), default=FollowerConfig().max_speed,
                   help="follower speed limit [m/s]")
    p.add_argument("--saturation", choices=("speed", "wheels"), default="speed")
    p.add_argument("--ff-source", choices=("backward", "intent"), default=None,
                   help="feed-forward from the leader's backward differences (paper) or its commanded step (intent); "
                        "default: intent behind --leader formation-aware (that hierarchy's), else backward")
    p.add_argument("--kappa", type=float, default=None,
                   help="limit the leader so that every slot stays <= kappa * --max-speed (default: no limit, or "
                        "the one --leader-checkpoint was trained with)")
    p.add_argument("--gives-way", choices=("speed", "steering"), default=None,
                   help="what yields when the leader's command is infeasible (with --kappa; default "
                        f"{FeasibilityConfig().gives_way})")
    p.add_argument("--disturbance", choices=sorted(DISTURBANCE_PRESETS), default="nominal",
                   help="disturbance preset of the test episodes (docs/disturbances.md)")
    p.add_argument("--leader-escape", nargs="?", const="zone", default=None, choices=ESCAPE_TRIGGERS,
                   help="the leader drives with the scripted edge escape on top and the limit's axis fallback "
                        "(hhypidrl.agents.escape; a leader that observes an acceleration limit); its trigger: zone "
                        "(the default) or predict (where the policy's own rollout leaves the world)")
    cli.add_accel_margin_flags(p)
    p.add_argument("--leader-table", type=cli.input_path, default=None, metavar="PT",
                   help="the leader drives by this min-time table (hhypidrl.agents.min_time_leader; solved and kept by "
                        "recipes/min_time_leader.py --table) instead of its policy, under the same limit: "
                        "--leader formation-aware --follower-accel A")
    cli.add_wall_shield_flags(p)
    cli.add_beam_plan_flags(p)
    p.add_argument("--follower-accel", type=cli.follower_accel_type, default=None, metavar="A_F",
                   help=cli.FOLLOWER_ACCEL_HELP)
    p.add_argument("--feedback", choices=("pd", "sqrt"), default=None,
                   help="the feedback of the law: the paper's PD, or the square-root controller for a finite "
                        "acceleration (default: sqrt with --follower-accel, else pd)")
    p.add_argument("--leader-accel", type=cli.follower_accel_type, default=None, metavar="A_L",
                   help="the follower acceleration the leader's limit (and --leader-table) plans for, instead of "
                        "--follower-accel's: a leader that asks more of the slots than the followers' a_f, for "
                        "followers that see its plan (--preview)")
    p.add_argument("--preview", type=cli.preview_type, default=None, metavar="H",
                   help="the preview law in place of the feed-forward and feedback: each follower plans over its "
                        "slot's next H steps of the leader's plan (control.preview_horizon; hhypidrl.preview); "
                        "needs --follower-accel")
    cli.add_link_flags(p)
    p.add_argument("--device", type=cli.device_type, default="cpu")
    p.add_argument("--threads", type=cli.threads_type, default=1)
    p.add_argument("--json", type=cli.json_file, default=None)
    p.add_argument("--out", type=cli.output_dir, default=None, help="folder for the figure and GIF (default: next to --json)")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--paired", action="store_true",
                   help="also run FF + PD (this config without the residual) on the same episodes and report the "
                        "paired per-episode differences (controller - FF + PD) with 95 %% intervals")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.followers is not None and args.controller != "hm-drl":
        p.error(f"--followers is the residual of --controller hm-drl; --controller {args.controller} has none")
    if args.paired and args.episodes < 2:
        p.error("--paired needs --episodes >= 2 (the 95 % interval of a paired difference over one episode is "
                "undefined)")
    if args.feedback == "sqrt" and args.follower_accel is None:
        p.error("--feedback sqrt plans with the followers' acceleration limit: give --follower-accel")
    if args.preview is not None and args.follower_accel is None:
        p.error("--preview plans with the followers' acceleration limit: give --follower-accel")
    if args.leader_accel is not None and (args.follower_accel is None or args.leader != "formation-aware"):
        p.error("--leader-accel sets the acceleration a formation-aware leader's limit plans for: give --leader "
                "formation-aware --follower-accel A_F")
    if args.preview is not None and args.feedback is not None:
        p.error(f"--preview replaces the feed-forward and the feedback: drop --feedback {args.feedback}")
    if args.gives_way is not None and args.kappa is None:
        p.error("--gives-way says what yields under the limit that --kappa sets: give --kappa (without it the "
                "leader keeps the limit it was trained with)")
    if args.out is not None and args.no_figures:
        p.error("--out is the folder of the figure and GIF, which --no-figures turns off: give one of them")
    if args.leader_checkpoint is not None and args.leader in ("pursuit", "pursuit-slow"):
        p.error(f"--leader-checkpoint is the policy of a learned leader; --leader {args.leader} is scripted and "
                "has none (use --leader shipped or formation-aware)")
    if args.paired and args.controller == "ff+pd":
        p.error("--paired compares --controller with FF + PD on the same episodes; --controller ff+pd would be "
                "paired with itself (give another --controller)")
    if args.gains is not None and args.kd is not None:
        p.error(f"--kd sets one gain of the law and --gains {args.gains} both: give one of them")
    dt = FormationEnvConfig().world.dt
    gains = cli.gain_fields(args, dt) or ({} if args.kd is None else {"kd": args.kd})
    control = controller_config(args.controller, ControlConfig(
        derivative=args.derivative, ff_signs=args.ff_signs, ff_centripetal_scale=args.ff_centripetal_scale, **gains,
        ff_source=args.ff_source or ("intent" if args.leader == "formation-aware" else "backward"),
        feedback=args.feedback or ("sqrt" if args.follower_accel else "pd"), preview_horizon=args.preview or 0,
        **cli.link_fields(args, disturbance_preset(args.disturbance))))
    label = formation_label(args.formation)
    policy = None
    if args.controller == "hm-drl":
        policy = load_residual_policy(args.followers, label, args.leader, args.device, args.disturbance,
                                      args.follower_accel, link_tag(control) + gains_tag(control, dt))
        if why := accel_mismatch(policy.env_config, args.follower_accel):
            if args.follower_accel is None:
                raise SystemExit(f"error: this residual {why}: give --follower-accel "
                                 f"{trained_accel(policy.env_config):g} (or another limit, to test it under one it "
                                 "was not trained for)")
            print(f"note: this residual {why}: evaluated under that limit all the same, a condition it was not "
                  "trained in (recipes/seed_study.py refuses it)")
        trained = policy.residual_control(control)              # its a_scaling, residual_hold, ff_source, feedback, gains
        if gains and (trained.kp, trained.kd) != (control.kp, control.kd):
            given = f"--gains {args.gains}" if args.gains else f"--kd {args.kd:g}"
            raise SystemExit(f"error: {given} asks for K_p = {control.kp:g}, K_d = {control.kd:g}, but this residual was "
                             f"trained on K_p = {trained.kp:g}, K_d = {trained.kd:g} (a residual only means what it was "
                             "trained on top of): drop the flag or give a residual trained with it")
        trained_h = ((policy.env_config or {}).get("control") or {}).get("preview_horizon", 0)
        if args.preview is not None and args.preview != trained_h:
            was = f"the preview law of H = {trained_h}" if trained_h else "no preview law"
            raise SystemExit(f"error: --preview {args.preview} asks for the preview law of H = {args.preview}, but this "
                             f"residual was trained on {was} (a residual only means what it was trained on top of): "
                             "drop the flag or give a residual trained with it")
        control = trained
    leader, trained = resolve_leader(args)
    try:
        feasibility = cli.with_accel_margins(args, feasibility_from_args(args, trained))
        if args.leader_accel is not None:
            feasibility = feasibility.replace(follower_max_accel=args.leader_accel)
    except ConfigError as e:
        p.error(str(e))
    config = FormationEnvConfig(formation=args.formation, control=control,
                                follower=FollowerConfig(max_speed=args.max_speed, saturation=args.saturation,
                                                        max_accel=args.follower_accel or 0.0),
                                feasibility=feasibility,
                                disturbance=disturbance_preset(args.disturbance))
    if policy is not None and (why := policy.mismatch(config)):
        raise SystemExit(f"error: {why}")
    try:
        walls, beam = cli.wall_shield(args, "--leader-table"), cli.beam_plan(args, "--leader-table")
    except ConfigError as e:
        p.error(str(e))
    if args.leader_table is not None:
        if not (config.feasibility.accel_enabled and config.feasibility.observe):
            p.error("--leader-table drives under a follower acceleration limit: --leader formation-aware "
                    "--follower-accel A")
        try:
            leader = MinTimeLeader.from_file(args.leader_table, config.feasibility, config.leader, config.world,
                                             walls=walls, beam=beam)
        except ValueError as e:
            p.error(f"--leader-table {e}")
    if args.leader_escape:
        try:
            leader, feasibility = with_edge_escape(leader, config.world, config.leader, config.feasibility,
                                                   EdgeEscapeConfig(trigger=args.leader_escape))
        except ConfigError as e:
            raise SystemExit(f"error: --leader-escape: {e} (--leader formation-aware --follower-accel A)")
        config = config.replace(feasibility=feasibility)
    t0 = time.perf_counter()
    if args.paired:
        summary, ref, paired, traj = evaluate_with_ff_pd(config, args.episodes, leader=leader, policy=policy,
                                                         seed=args.seed, device=args.device)
        summary["paired_vs_ff_pd"] = {k: list(v) for k, v in paired.items()}
        summary["ff_pd"] = {k: v for k, v in ref.items() if k != "per_episode"}
        summary.pop("per_episode")
    else:
        summary, traj = evaluate(lambda b: make_formation_env(config, num_envs=b, device=args.device,
                                                              leader_policy=leader, observation=observation_of(policy)),
                                 args.episodes, policy=policy, seed=args.seed)
    summary.update(wall_s=time.perf_counter() - t0, controller=args.controller, formation=label,
                   leader=args.leader, disturbance=args.disturbance, seed=args.seed, config=config.to_dict(),
                   follower_accel=args.follower_accel, leader_accel=args.leader_accel,
                   leader_escape=args.leader_escape,
                   leader_table=None if args.leader_table is None else str(args.leader_table),
                   leader_walls=None if walls is None else walls.to_dict(),
                   leader_beam=None if beam is None else beam.to_dict())
    law = f"preview H = {control.preview_horizon}" if control.preview_horizon else f"{control.feedback} feedback"
    limit = f" / a_f = {args.follower_accel:g} m/s^2, {law}" if args.follower_accel else ""
    print(f"{args.controller} / {label} / leader={args.leader} / {args.disturbance}{limit}: "
          f"{summary['episodes']} episodes, seed {args.seed}")
    print(f"  AvgPosErr  {summary['avg_pos_err']:.3f} +- {summary['avg_pos_err_ci95']:.3f} m")
    print(f"  AvgDistErr {summary['avg_dist_err']:.3f} +- {summary['avg_dist_err_ci95']:.3f} m")
    print(f"  success    {100 * summary['success_rate']:.1f} % [{100 * summary['success_rate_ci95_low']:.1f}, "
          f"{100 * summary['success_rate_ci95_high']:.1f}]  (reached {100 * summary['reached_rate']:.1f} %, "
          f"collided {100 * summary['collided_rate']:.1f} %, mean steps {summary['steps']:.1f})")
    print(f"  followers' acceleration mean {summary['accel_mean']:.2f}, p95 {summary['accel_p95']:.2f}, max "
          f"{summary['accel_max']:.2f} m/s^2; jerk mean {summary['jerk_mean']:.1f}, p95 {summary['jerk_p95']:.1f} m/s^3")
    print(f"  wall time  {summary['wall_s']:.1f} s")
    if args.paired:
        (dp, hp), (dd, hd) = summary["paired_vs_ff_pd"]["avg_pos_err"], summary["paired_vs_ff_pd"]["avg_dist_err"]
        ref = summary["ff_pd"]
        print(f"  paired vs FF + PD ({ref['avg_pos_err']:.3f} m, {ref['avg_dist_err']:.3f} m) on the same episodes: "
              f"AvgPosErr {dp:+.4f} ± {hp:.4f} m, AvgDistErr {dd:+.4f} ± {hd:.4f} m")
    out = args.out or (args.json.parent if args.json else None)
    if out is not None and not args.no_figures:
        from hhypidrl.plotting.formation import animate_formation, fig_formation_trajectory
        law_tag = f"_preview{control.preview_horizon}" if control.preview_horizon else ""
        stem = f"{args.controller}{law_tag}_{label}".replace("+", "")
        title = f"{args.controller}, {label}, leader={args.leader}"
        summary["figure"] = str(fig_formation_trajectory(traj, Path(out) / f"{stem}.png", title=title))
        summary["animation"] = str(animate_formation(traj, Path(out) / f"{stem}.gif", title=title))
    if args.json:
        write_json(summary, args.json)
    return summary


if __name__ == "__main__":
    cli.run(main)
