"""SAC training loop of the leader: collect, store, update, evaluate, keep the best, checkpoint, log.

A run folder holds ``config.json``, ``logs/`` (TorchRL ``CSVLogger``), ``last.pt`` and ``buffer/``
(everything needed to resume), ``best.pt`` (the best policy by deterministic evaluation success,
then fewer steps: what RL Zoo's evaluation callback keeps), ``evals.pt`` (trajectories of every
evaluation, for Fig. 4) and ``figures/``.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import RewardSum
from tqdm.auto import tqdm

from ..agents.leader import LEADER_ACT_DIM, LEADER_OBS_DIM, leader_policy_state
from ..agents.sac import SACAgent, make_sac_agent
from ..config import LeaderEnvConfig, LeaderSACConfig
from ..envs.factory import make_leader_env
from ..evaluation import leader_episode_stats, leader_rollout, summarize_leader
from ..runs import atomic_dump_dir, atomic_save, make_logger, truncate_logs, write_json

REPLAY_KEYS = ("observation", "action", ("next", "observation"), ("next", "reward"), ("next", "done"),
               ("next", "terminated"))
TRAJ_WORLDS = 4


def build_agent(cfg: LeaderSACConfig, device) -> SACAgent:
    return make_sac_agent(LEADER_OBS_DIM, LEADER_ACT_DIM, hidden=cfg.hidden, gamma=cfg.gamma, tau=cfg.tau,
                          actor_lr=cfg.actor_lr, critic_lr=cfg.critic_lr, alpha=cfg.alpha,
                          learn_alpha=cfg.learn_alpha, alpha_lr=cfg.alpha_lr,
                          target_entropy=-float(LEADER_ACT_DIM), device=device)


def _first_episode_paths(rollout, n: int) -> list[dict]:
    """Pose sequences ``[T_i, 3]`` and targets of the first episode of the first ``n`` worlds."""
    stats = leader_episode_stats(rollout)
    paths = []
    for i in range(min(n, rollout.shape[0])):
        t = int(stats["steps"][i])
        pose = torch.cat((rollout["pose"][i, :1], rollout["next", "pose"][i, :t]), 0)
        paths.append({"pose": pose.cpu(), "target": rollout["target"][i, 0].cpu(), "success": bool(stats["success"][i])})
    return paths


class LeaderTrainer:
    """Holds one run's state; ``run()`` trains until a budget in the config is spent."""

    def __init__(self, run_dir: str | Path, train_cfg: LeaderSACConfig | None = None,
                 env_cfg: LeaderEnvConfig | None = None, *, seed: int = 0, device: str = "cpu",
                 resume: bool = False, progress: bool = True):
        self.run_dir = Path(run_dir)
        if resume:
            saved = json.loads((self.run_dir / "config.json").read_text())
            train_cfg = LeaderSACConfig.from_dict(saved["train"])
            env_cfg = LeaderEnvConfig.from_dict(saved["env"])
            seed = saved["seed"]
        elif (self.run_dir / "last.pt").exists():
            raise FileExistsError(f"{self.run_dir} already holds a run; pass resume=True (--resume) or pick another folder")
        self.cfg = train_cfg or LeaderSACConfig()
        self.env_cfg = env_cfg or LeaderEnvConfig()
        self.seed, self.device, self.progress = seed, torch.device(device), progress
        self.run_dir.mkdir(parents=True, exist_ok=True)
        (self.run_dir / "figures").mkdir(exist_ok=True)
        if self.cfg.threads:
            torch.set_num_threads(self.cfg.threads)
        torch.manual_seed(seed)
        self.agent = build_agent(self.cfg, self.device)
        self.buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(self.cfg.buffer_size, device=self.device),
                                             batch_size=self.cfg.batch_size)
        self.frames = self.episodes = self.updates = 0
        self.wall = 0.0
        self.best_score: tuple[float, float] | None = None
        self.evals: list[dict] = []
        if resume:
            self._load()
        else:
            write_json({"train": self.cfg.to_dict(), "env": self.env_cfg.to_dict(), "seed": seed,
                        "device": str(device), "command": " ".join(sys.argv)}, self.run_dir / "config.json")
        self.logger = make_logger(self.run_dir)

    # ---------------------------------------------------------------- checkpoints
    def _save(self) -> None:
        atomic_dump_dir(self.buffer.dumps, self.run_dir / "buffer")
        atomic_save({"agent": self.agent.state_dict(), "frames": self.frames, "episodes": self.episodes,
                     "updates": self.updates, "wall": self.wall, "best_score": self.best_score,
                     "torch_rng": torch.get_rng_state()}, self.run_dir / "last.pt")
        atomic_save(self.evals, self.run_dir / "evals.pt")

    def _load(self) -> None:
        state = torch.load(self.run_dir / "last.pt", map_location=self.device, weights_only=False)
        self.agent.load_state_dict(state["agent"])
        self.frames, self.episodes, self.updates = state["frames"], state["episodes"], state["updates"]
        self.wall, self.best_score = state["wall"], state["best_score"]
        torch.set_rng_state(state["torch_rng"])
        self.buffer.loads(str(self.run_dir / "buffer"))
        evals_path = self.run_dir / "evals.pt"
        self.evals = torch.load(evals_path, weights_only=False) if evals_path.exists() else []
        truncate_logs(self.run_dir, {"episode": self.episodes, "train": self.frames, "eval": self.frames})

    # ---------------------------------------------------------------- evaluation
    def evaluate(self) -> dict:
        rollout = leader_rollout(self.agent.actor, episodes=self.cfg.eval_episodes, seed=self.cfg.eval_seed,
                                 config=self.env_cfg, device=self.device)
        summary = summarize_leader(leader_episode_stats(rollout, self.env_cfg))
        for k in ("success_rate", "avg_reward", "avg_steps"):
            self.logger.log_scalar(f"eval/{k}", summary[k], step=self.frames)
        self.logger.log_scalar("eval/wall_s", self.wall, step=self.frames)
        self.logger.log_scalar("eval/updates", self.updates, step=self.frames)
        self.evals.append({"frames": self.frames, "episodes": self.episodes, "wall": self.wall,
                           "summary": summary, "paths": _first_episode_paths(rollout, TRAJ_WORLDS)})
        score = (summary["success_rate"], -summary["avg_steps"])
        if self.best_score is None or score > tuple(self.best_score):
            self.best_score = score
            meta = {"frames": self.frames, "updates": self.updates, "wall_s": self.wall, "seed": self.seed,
                    "eval": {k: summary[k] for k in ("success_rate", "avg_steps", "avg_reward", "episodes")},
                    "eval_seed": self.cfg.eval_seed}
            atomic_save(leader_policy_state(self.agent.actor, hidden=self.cfg.hidden, env_config=self.env_cfg,
                                            meta=meta), self.run_dir / "best.pt")
        return summary

    # ---------------------------------------------------------------- main loop
    def _budget_left(self) -> bool:
        c = self.cfg
        return not ((c.max_frames and self.frames >= c.max_frames)
                    or (c.max_episodes and self.episodes >= c.max_episodes)
                    or (c.max_minutes and self.wall >= 60 * c.max_minutes))

    def _log_episodes(self, batch) -> None:
        done = batch["next", "done"].squeeze(-1)
        if not done.any():
            return
        ends = batch["next"][done]
        for r, s, ok in zip(ends["episode_reward"].squeeze(-1).tolist(), ends["step_count"].squeeze(-1).tolist(),
                            ends["reached"].squeeze(-1).tolist()):
            self.episodes += 1
            self.logger.log_scalar("episode/reward", r, step=self.episodes)
            self.logger.log_scalar("episode/steps", s, step=self.episodes)
            self.logger.log_scalar("episode/success", float(ok), step=self.episodes)

    def run(self) -> dict:
        c = self.cfg
        env = make_leader_env(self.env_cfg, num_envs=c.num_envs, device=self.device,
                              seed=self.seed + 1000 * (self.frames // c.frames_per_batch))
        env.append_transform(RewardSum())
        random_frames = max(0, c.init_random_frames - self.frames)
        collector = Collector(env, self.agent.actor, frames_per_batch=c.frames_per_batch, total_frames=-1,
                              init_random_frames=random_frames, device=self.device,
                              auto_register_policy_transforms=False, track_traj_ids=False)
        last_eval = self.frames if self.evals else -c.eval_every_frames
        bar = tqdm(total=c.max_frames or None, initial=self.frames, unit="frame", disable=not self.progress,
                   dynamic_ncols=True, desc="leader SAC")
        t_start = time.perf_counter() - self.wall
        summary: dict = {}
        losses: dict = {}
        try:
            for batch in collector:
                self.frames += batch.numel()
                self._log_episodes(batch)
                self.buffer.extend(batch.select(*REPLAY_KEYS).reshape(-1))
                if self.frames >= c.init_random_frames:
                    for _ in range(c.updates_per_batch):
                        losses = self.agent.update(self.buffer.sample())
                        self.updates += 1
                self.wall = time.perf_counter() - t_start
                bar.update(batch.numel())
                if self.frames - last_eval >= c.eval_every_frames or not self._budget_left():
                    last_eval = self.frames
                    summary = self.evaluate()
                    for k, v in losses.items():
                        self.logger.log_scalar(f"train/{k}", float(v), step=self.frames)
                    self.wall = time.perf_counter() - t_start
                    self._save()
                    bar.set_postfix(success=f"{summary['success_rate']:.3f}", steps=f"{summary['avg_steps']:.1f}",
                                    best=f"{self.best_score[0]:.3f}", upd=self.updates)
                if not self._budget_left():
                    break
        finally:
            collector.shutdown()
            bar.close()
        return {"frames": self.frames, "episodes": self.episodes, "updates": self.updates, "wall_s": self.wall,
                "last_eval": summary, "best_score": self.best_score}
