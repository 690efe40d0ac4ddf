"""Train the HM-DRL residual: one SAC + prioritised-replay learner per follower (paper Algorithm 1).

    python recipes/sac_followers_per.py                          # quick preset, triangle, ~15 min on 2 cores
    python recipes/sac_followers_per.py --preset paper           # Table 5 values, 10 000 episodes
    python recipes/sac_followers_per.py --formation line --run-dir runs/f_line
    python recipes/sac_followers_per.py --run-dir runs/x --resume
    python recipes/sac_followers_per.py --set learner=list       # the followers' learners one after the other

The followers' learners are updated in one batched step by default (``learner=team``,
``BatchedFollowerTeam``); ``learner=list`` steps them one after the other (``FollowerTeam``): the same
update, and the same checkpoints, so a run folder of either resumes with the other.

The leader is the frozen shipped policy. After training, ``best.pt`` is evaluated on 200 test
episodes (seed 0) beside the FF + PD baseline on the same episodes, on the training formation and,
to test the paper's scalability claim, on the other of triangle / line; results go to
``final_eval.json`` and figures (Figs. 8-12, a GIF) to ``figures/``.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import torch

from hhypidrl.agents.followers import load_follower_policy
from hhypidrl.agents.leader import load_leader_policy
from hhypidrl.config import ConfigError, FormationConfig, FormationEnvConfig
from hhypidrl.config.base import parse_overrides, with_overrides
from hhypidrl.config.follower_sac import FOLLOWER_PRESETS
from hhypidrl.envs.factory import make_formation_env
from hhypidrl.formation_eval import controller_config, evaluate
from hhypidrl.plotting.followers import follower_run_figures
from hhypidrl.plotting.formation import animate_formation, fig_formation_trajectory
from hhypidrl.runs import write_json
from hhypidrl.training.followers import FollowerTrainer


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=sorted(FOLLOWER_PRESETS), default="quick")
    p.add_argument("--formation", default="triangle")
    p.add_argument("--run-dir", type=Path, default=None, help="default runs/followers_<preset>_<formation>_s<seed>")
    p.add_argument("--resume", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE", help="override FollowerSACConfig fields")
    p.add_argument("--env-set", nargs="*", default=[], metavar="PATH=VALUE",
                   help="override FormationEnvConfig fields by dotted path, e.g. control.ff_signs=paper control.kd=0")
    p.add_argument("--test-episodes", type=int, default=200)
    p.add_argument("--no-progress", action="store_true")
    return p.parse_args(argv)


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
    run_dir = args.run_dir or Path("runs") / f"followers_{args.preset}_{args.formation}_s{args.seed}"
    try:
        train_cfg = FOLLOWER_PRESETS[args.preset].replace(**parse_overrides(args.set))
        env_cfg = with_overrides(FormationEnvConfig(formation=FormationConfig(name=args.formation),
                                                    leader_deterministic=False), parse_overrides(args.env_set))
    except ConfigError as err:
        raise SystemExit(f"error: {err}")
    trainer = FollowerTrainer(run_dir, train_cfg, env_cfg, seed=args.seed, device=args.device, resume=args.resume,
                              progress=not args.no_progress)
    if args.resume and args.set:
        trainer.extend_budget(**parse_overrides(args.set))
    result = trainer.run()
    print(f"trained {result['frames']} frames, {result['episodes']} episodes, {result['updates']} updates per "
          f"follower in {result['wall_s']:.0f} s; best eval score {result['best_score']}")
    policy = load_follower_policy(run_dir / "best.pt", device=args.device)
    leader = load_leader_policy(device=args.device)
    report = {"train_wall_s": result["wall_s"], "updates": result["updates"], "frames": result["frames"]}
    fig_dir = run_dir / "figures"
    trained_on = trainer.env_cfg.formation.name
    for k, name in enumerate(dict.fromkeys((trained_on, "triangle", "line"))):
        cfg = trainer.env_cfg.replace(formation=FormationConfig(name=name))
        res = test_on(cfg, policy, leader, args.test_episodes, args.device)
        report[name] = {c: r["summary"] for c, r in res.items()}
        traj = res["hm-drl"]["trajectory"]
        fig_formation_trajectory(traj, fig_dir / f"fig{11 + k}_test_{name}.png",
                                 title=f"HM-DRL ({trained_on}-trained) on {name}: test episode 0")
        if name == trained_on:
            animate_formation(traj, fig_dir / f"test_{name}.gif", title=f"HM-DRL on {name}")
        h, b = report[name]["hm-drl"], report[name]["ff+pd"]
        print(f"{name:9s} {args.test_episodes} episodes seed 0 | HM-DRL AvgPosErr {h['avg_pos_err']:.3f} ± "
              f"{h['avg_pos_err_ci95']:.3f} m, AvgDistErr {h['avg_dist_err']:.3f} m, success "
              f"{100 * h['success_rate']:.1f} % | FF+PD {b['avg_pos_err']:.3f} ± {b['avg_pos_err_ci95']:.3f} m, "
              f"{b['avg_dist_err']:.3f} m, {100 * b['success_rate']:.1f} %")
    write_json(report, run_dir / "final_eval.json")
    follower_run_figures(run_dir, trainer.evals, trainer.n_followers)
    print(f"run folder: {run_dir}")
    return report


if __name__ == "__main__":
    main()
