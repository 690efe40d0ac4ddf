"""Train Stable-Baselines3 SAC on ``gymnasium.make("hhypidrl/LeaderNav-v0")``; score it with our evaluator.

    python recipes/sb3_leader.py --json docs/results/sb3_leader/sb3_leader.json   # the measured run
    python recipes/sb3_leader.py --timesteps 3000 --no-progress                    # a smoke run

The proof that the Gymnasium export is a real environment: an outside learner, fed only through
``gymnasium.make`` (``--n-envs`` copies in SB3's ``DummyVecEnv``), learns the task. The budget is in env
timesteps, so a rerun does the same work on any machine; the wall time is reported. During training
the deterministic policy is scored every ``--eval-every`` timesteps on ``--eval-episodes`` validation
episodes (seed 12345, as our trainer does) and the best model is kept (RL Zoo's EvalCallback rule:
higher success, then fewer steps). The kept model is then evaluated by ``hhypidrl.leader_eval`` on the
200 test episodes of seed 0 that ``recipes/evaluate_leader.py`` uses for the shipped leader.

The run folder holds config.json, logs/ (SB3's progress.csv, and TensorBoard events with
``--logger tensorboard``), best_model.zip, final_model.zip, figures/ and final_eval.json; ``--json OUT``
writes the keys of ``recipes/evaluate_leader.py --json`` plus ``train_wall_s``. Needs the ``[sb3]`` extra.

The kept model is read back with ``hhypidrl.gym.sb3.load_sb3_parameters`` (its SHA-256 recorded when it was saved,
then only its ``*.pth`` state dicts, ``weights_only=True``), never with SB3's ``SAC.load``, which unpickles the zip's
``data`` entry (cloudpickle: opening a tampered file would run code in it).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import torch
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from tqdm.auto import tqdm

from hhypidrl import cli
from hhypidrl.agents.escape import escape_summary
from hhypidrl.checkpoints import sha256_file
from hhypidrl.config import LeaderEnvConfig
from hhypidrl.leader_eval import evaluate_leader, leader_episode_stats, leader_rollout, summarize_leader
from hhypidrl.gym import LEADER_NAV_ID
from hhypidrl.gym.sb3 import SB3Policy, load_sb3_parameters
from hhypidrl.plotting.leader import fig_test_trajectories
from hhypidrl.runs import write_json


def ent_coef_type(text: str):
    """``--ent-coef``: ``auto``, ``auto_<init>`` (learned, from a positive finite ``init``) or a fixed positive finite
    value, checked at parse time (SB3 itself reads ``auto<anything>`` as ``auto`` and fails on the rest only when the
    model is built, after the run folder is written)."""
    number = cli.float_in(0.0, 1e6, lo_open=True)
    if text == "auto":
        return text
    if text.startswith("auto_"):
        try:
            number(text[len("auto_"):])
        except argparse.ArgumentTypeError:
            raise argparse.ArgumentTypeError(f"must be 'auto', 'auto_<init>' with init a finite number in "
                                             f"(0.0, 1000000.0], or such a number, got {text!r}") from None
        return text
    try:
        return number(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"must be 'auto', 'auto_<init>' or a finite number in (0.0, 1000000.0], "
                                         f"got {text!r}") from None


ent_coef_type.__name__ = "entropy coefficient"


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--timesteps", type=cli.int_in(1, 10 ** 9), default=60_000,
                   help="env timesteps of training (all copies together)")
    p.add_argument("--n-envs", type=cli.int_in(1, 1024), default=8, help="gymnasium.make copies in SB3's DummyVecEnv")
    p.add_argument("--learning-rate", type=cli.float_in(0.0, 1.0, lo_open=True), default=1e-3)
    p.add_argument("--batch-size", type=cli.int_in(1, 10 ** 6), default=256, help="at most --buffer-size")
    p.add_argument("--buffer-size", type=cli.int_in(1, 10 ** 7), default=300_000)
    p.add_argument("--learning-starts", type=cli.int_in(0, 10 ** 9), default=2048,
                   help="uniform-random timesteps before learning")
    p.add_argument("--train-freq", type=cli.int_in(1, 10 ** 6), default=1, help="vec-env steps between gradient phases")
    p.add_argument("--gradient-steps", type=cli.int_in(1, 10 ** 4), default=1, help="gradient steps per phase")
    p.add_argument("--gamma", type=cli.float_in(0.0, 1.0, lo_open=True), default=0.99)
    p.add_argument("--tau", type=cli.float_in(0.0, 1.0, lo_open=True), default=0.005)
    p.add_argument("--ent-coef", type=ent_coef_type, default="auto",
                   help="'auto', 'auto_<init>' (learned from init > 0) or a fixed value > 0")
    p.add_argument("--net-arch", type=cli.int_in(1, 4096), nargs="+", default=[256, 256],
                   help="hidden layer widths")
    p.add_argument("--eval-every", type=cli.int_in(0, 10 ** 9), default=8192,
                   help="validation period [timesteps] (0 = only at the end)")
    p.add_argument("--eval-episodes", type=cli.episodes_type, default=200)
    p.add_argument("--eval-seed", type=cli.seed_type, default=12345)
    p.add_argument("--test-episodes", type=cli.episodes_type, default=200)
    p.add_argument("--seed", type=cli.seed_type, default=0)
    p.add_argument("--threads", type=cli.threads_type, default=1, help="torch threads")
    p.add_argument("--device", type=cli.device_type, default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--logger", choices=("csv", "tensorboard"), default="csv")
    p.add_argument("--run-dir", type=cli.output_dir, default=None, help="default runs/sb3_leader_s<seed>")
    p.add_argument("--json", type=cli.json_file, default=None, help="also write the test summary here")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    if args.batch_size > args.buffer_size:       # SB3 would sample the same few transitions over and over
        p.error(f"argument --batch-size: {args.batch_size} is larger than --buffer-size {args.buffer_size}")
    return args


def ent_coef(value):
    """SB3's ``ent_coef`` of a parsed ``--ent-coef`` (a string ``auto...`` or a number)."""
    return value if isinstance(value, str) else float(value)


class ValidationCallback(BaseCallback):
    """Score the deterministic policy on our validation episodes every ``every`` timesteps (and at the
    end), log it, keep the best model; advance a tqdm bar. Validation time counts toward the wall time."""

    def __init__(self, run_dir: Path, every: int, episodes: int, seed: int, config: LeaderEnvConfig,
                 total: int, progress: bool):
        super().__init__()
        self.run_dir, self.every, self.episodes, self.seed, self.config = run_dir, every, episodes, seed, config
        self.bar = tqdm(total=total, unit="step", desc="SB3 SAC", disable=not progress, dynamic_ncols=True)
        self.best: tuple | None = None
        self.best_sha256: str | None = None
        self.last = 0
        self.history: list[dict] = []

    def validate(self) -> None:
        rollout = leader_rollout(SB3Policy(self.model), episodes=self.episodes, seed=self.seed, config=self.config,
                                 device=self.model.device)
        s = summarize_leader(leader_episode_stats(rollout, self.config))
        self.logger.record("eval/success_rate", s["success_rate"])
        self.logger.record("eval/avg_steps", s["avg_steps"])
        self.logger.record("eval/avg_reward", s["avg_reward"])
        self.logger.dump(self.num_timesteps)
        score = (s["success_rate"], -s["avg_steps"])
        if self.best is None or score > self.best:
            self.best = score
            self.model.save(self.run_dir / "best_model.zip")
            self.best_sha256 = sha256_file(self.run_dir / "best_model.zip")
        self.history.append({"timesteps": self.num_timesteps, "success_rate": s["success_rate"],
                             "avg_steps": s["avg_steps"], "loadavg_1min": os.getloadavg()[0]})
        self.bar.set_postfix(success=f"{s['success_rate']:.3f}", best=f"{self.best[0]:.3f}")

    def _on_step(self) -> bool:
        self.bar.update(self.model.n_envs)
        if self.every and self.num_timesteps - self.last >= self.every:
            self.last = self.num_timesteps
            self.validate()
        return True

    def _on_training_end(self) -> None:
        if self.num_timesteps != self.last:
            self.validate()
        self.bar.close()


def main(argv=None) -> dict:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    run_dir = args.run_dir or Path("runs") / f"sb3_leader_s{args.seed}"
    if (run_dir / "config.json").exists():
        raise SystemExit(f"error: --run-dir: {run_dir} already holds a run (config.json); pick another folder")
    run_dir.mkdir(parents=True, exist_ok=True)
    config = LeaderEnvConfig()
    write_json({"args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
                "env": config.to_dict(), "command": " ".join(sys.argv)}, run_dir / "config.json")
    env = make_vec_env(LEADER_NAV_ID, n_envs=args.n_envs, seed=args.seed)
    model = SAC("MlpPolicy", env, learning_rate=args.learning_rate, buffer_size=args.buffer_size,
                learning_starts=args.learning_starts, batch_size=args.batch_size, tau=args.tau, gamma=args.gamma,
                train_freq=args.train_freq, gradient_steps=args.gradient_steps, ent_coef=ent_coef(args.ent_coef),
                policy_kwargs={"net_arch": list(args.net_arch)}, seed=args.seed, device=args.device, verbose=0)
    formats = ["csv", "tensorboard"] if args.logger == "tensorboard" else ["csv"]
    model.set_logger(configure(str(run_dir / "logs"), formats))
    callback = ValidationCallback(run_dir, args.eval_every, args.eval_episodes, args.eval_seed, config,
                                  args.timesteps, not args.no_progress)
    load_start = os.getloadavg()
    t0 = time.perf_counter()
    model.learn(total_timesteps=args.timesteps, callback=callback, log_interval=10)
    train_wall = time.perf_counter() - t0
    during = [h["loadavg_1min"] for h in callback.history]
    load = {"start": list(load_start), "end": list(os.getloadavg()), "at_validations_1min_max": max(during),
            "at_validations_1min_mean": sum(during) / len(during), "cpus": os.cpu_count()}
    model.save(run_dir / "final_model.zip")
    load_sb3_parameters(model, run_dir / "best_model.zip", sha256=callback.best_sha256)   # model now holds the best
    best = model
    t1 = time.perf_counter()
    summary, rollout = evaluate_leader(SB3Policy(best), episodes=args.test_episodes, seed=0, config=config,
                                       device=args.device)
    summary["wall_s"] = time.perf_counter() - t1
    summary["checkpoint"] = str(run_dir / "best_model.zip")
    summary["seed"] = 0
    summary.update(leader="sb3", formation=None, feasibility=config.feasibility.to_dict(), edge_starts=0.0,
                   **escape_summary(None))                                          # evaluate_leader's keys
    summary.update(train_wall_s=train_wall, train_timesteps=int(model.num_timesteps), train_seed=args.seed,
                   best_validation={"success_rate": callback.best[0], "avg_steps": -callback.best[1]},
                   validation=callback.history, loadavg=load, learner="stable-baselines3 SAC",
                   sb3_args={k: v for k, v in vars(args).items() if k not in ("json", "run_dir", "no_progress")})
    write_json(summary, run_dir / "final_eval.json")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        write_json(summary, args.json)
    fig_test_trajectories(rollout, leader_episode_stats(rollout, config), run_dir / "figures" / "test_trajectories.png")
    lo, hi = summary["success_rate_ci"]
    print(f"trained {model.num_timesteps} timesteps in {train_wall:.0f} s (1-min load average at validations: "
          f"mean {load['at_validations_1min_mean']:.2f}, max {load['at_validations_1min_max']:.2f} "
          f"on {os.cpu_count()} CPUs)")
    print(f"best_model on {summary['episodes']} test episodes (seed 0): success {100 * summary['success_rate']:.1f} % "
          f"[{100 * lo:.1f}, {100 * hi:.1f}], steps {summary['avg_steps']:.1f} ± {summary['avg_steps_ci']:.1f}, "
          f"reward {summary['avg_reward']:.1f}")
    print(f"run folder: {run_dir}")
    return summary


if __name__ == "__main__":
    cli.run(main)                    # a refused checkpoint (or other bad input) is one "error:" line, exit code 2
