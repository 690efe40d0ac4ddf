"""The off-policy training loop shared by the leader and the followers.

collect (TorchRL ``Collector``) -> store -> update -> evaluate every ``eval_every_frames`` ->
keep the best policy by evaluation score (what RL Zoo's evaluation callback does) -> checkpoint.

A run folder holds ``config.json``, ``logs/`` (TorchRL ``CSVLogger``; with ``logger="tensorboard"`` also
TorchRL's ``TensorboardLogger``, the same scalars plus the figures as images), ``last.pt`` and
``buffer/`` (everything needed to resume), ``best.pt`` (the kept policy), ``evals.pt``
(per-evaluation summaries and trajectories, for the figures) and ``figures/``. Resuming reads only
the folder; episodes in flight at the checkpoint restart from fresh resets.
"""
from __future__ import annotations

import json
import sys
import time
from abc import ABC, abstractmethod
from pathlib import Path

import torch
from torchrl.collectors import Collector
from tqdm.auto import tqdm

from ..runs import atomic_dump_dir, atomic_save, make_logger, truncate_logs, write_json


class OffPolicyTrainer(ABC):
    """Subclasses set ``train_cfg_cls``/``env_cfg_cls`` and implement the hooks below."""

    train_cfg_cls: type
    env_cfg_cls: type
    desc = "SAC"

    def __init__(self, run_dir, train_cfg=None, env_cfg=None, *, seed: int = 0, device: str = "cpu",
                 resume: bool = False, progress: bool = True, logger: str = "csv"):
        self.run_dir = Path(run_dir)
        if resume:
            saved = json.loads((self.run_dir / "config.json").read_text())
            train_cfg = self.train_cfg_cls.from_dict(saved["train"])
            env_cfg = self.env_cfg_cls.from_dict(saved["env"])
            seed = saved["seed"]
        elif (self.run_dir / "last.pt").exists():
            raise FileExistsError(f"{self.run_dir} already holds a run; pass resume=True (--resume) or pick another folder")
        self.cfg = train_cfg if train_cfg is not None else self.train_cfg_cls()
        self.env_cfg = env_cfg if env_cfg is not None else self.env_cfg_cls()
        self.seed, self.device, self.progress = seed, torch.device(device), progress
        self.run_dir.mkdir(parents=True, exist_ok=True)
        (self.run_dir / "figures").mkdir(exist_ok=True)
        if self.cfg.threads:
            torch.set_num_threads(self.cfg.threads)
        torch.manual_seed(seed)
        self.build_learner()
        self.frames = self.episodes = self.updates = 0
        self.wall = 0.0
        self.best_score: tuple | None = None
        self.evals: list[dict] = []
        if resume:
            self._load()
        else:
            write_json({"train": self.cfg.to_dict(), "env": self.env_cfg.to_dict(), "seed": seed,
                        "device": str(device), "command": " ".join(sys.argv)}, self.run_dir / "config.json")
        self.logger = make_logger(self.run_dir, logger)

    # ------------------------------------------------------------------ hooks
    @abstractmethod
    def build_learner(self) -> None:
        """Create the networks, optimisers and replay buffer(s)."""
        ...

    @abstractmethod
    def make_env(self, seed: int):
        """The batched training env (``num_envs`` worlds)."""
        ...

    @property
    @abstractmethod
    def policy(self):
        """The acting module handed to the collector."""
        ...

    @abstractmethod
    def store(self, batch) -> None:
        ...

    def reward_terms(self, batch) -> dict:
        """Mean per-step reward terms of a collected batch, logged as ``train/reward_<term>`` (averaged over
        the batches since the last evaluation); none by default."""
        return {}

    def can_update(self) -> bool:
        """Whether the learner has data to sample from (checked before each batch's updates)."""
        return True

    @abstractmethod
    def update_step(self) -> dict:
        """One optimisation step; returns scalar losses for logging."""
        ...

    @abstractmethod
    def finished_episodes(self, batch) -> list[dict[str, float]]:
        """Per-episode scalars of the episodes that ended in ``batch``."""
        ...

    @abstractmethod
    def evaluate_policy(self) -> tuple[dict, tuple, dict]:
        """``(summary, score, extra)``: larger ``score`` is better; ``extra`` is stored in evals.pt."""
        ...

    @abstractmethod
    def best_state(self, summary: dict) -> dict:
        """What ``best.pt`` holds (small: the policy and what is needed to load it)."""
        ...

    @abstractmethod
    def learner_state(self) -> dict:
        ...

    @abstractmethod
    def load_learner_state(self, state: dict) -> None:
        ...

    @abstractmethod
    def dump_buffers(self, path: str) -> None:
        ...

    @abstractmethod
    def load_buffers(self, path: str) -> None:
        ...

    BUDGET_FIELDS = ("max_frames", "max_episodes", "max_minutes", "threads")

    def extend_budget(self, **budget) -> None:
        """Change the stopping budget (or the thread count) of a (resumed) run; other fields are fixed
        once a run exists: repeating their current value is allowed, changing it is an error."""
        current = self.cfg.to_dict()
        fixed = {k for k in set(budget) - set(self.BUDGET_FIELDS) if current.get(k, object()) != budget[k]}
        if fixed:
            raise ValueError(f"only {self.BUDGET_FIELDS} can change on resume, got changed {sorted(fixed)}")
        budget = {k: v for k, v in budget.items() if k in self.BUDGET_FIELDS}
        if budget.get("threads"):
            torch.set_num_threads(budget["threads"])
        self.cfg = self.cfg.replace(**budget)
        path = self.run_dir / "config.json"
        saved = json.loads(path.read_text())
        saved["train"].update(budget)
        write_json(saved, path)

    # ------------------------------------------------------------------ checkpoints
    def _save(self) -> None:
        atomic_dump_dir(self.dump_buffers, self.run_dir / "buffer")
        atomic_save({"learner": self.learner_state(), "frames": self.frames, "episodes": self.episodes,
                     "updates": self.updates, "wall": self.wall, "best_score": self.best_score,
                     "torch_rng": torch.get_rng_state()}, self.run_dir / "last.pt")
        atomic_save(self.evals, self.run_dir / "evals.pt")

    def _load(self) -> None:
        state = torch.load(self.run_dir / "last.pt", map_location=self.device, weights_only=False)
        self.load_learner_state(state["learner"])
        self.frames, self.episodes, self.updates = state["frames"], state["episodes"], state["updates"]
        self.wall, self.best_score = state["wall"], state["best_score"]
        torch.set_rng_state(state["torch_rng"])
        self.load_buffers(str(self.run_dir / "buffer"))
        evals_path = self.run_dir / "evals.pt"
        self.evals = torch.load(evals_path, weights_only=False) if evals_path.exists() else []
        truncate_logs(self.run_dir, {"episode": self.episodes, "train": self.frames, "eval": self.frames})

    # ------------------------------------------------------------------ evaluation
    def evaluate(self) -> dict:
        summary, score, extra = self.evaluate_policy()
        for k, v in summary.items():
            if isinstance(v, (int, float)):
                self.logger.log_scalar(f"eval/{k}", v, step=self.frames)
        self.logger.log_scalar("eval/wall_s", self.wall, step=self.frames)
        self.logger.log_scalar("eval/updates", self.updates, step=self.frames)
        self.evals.append({"frames": self.frames, "episodes": self.episodes, "updates": self.updates,
                           "wall": self.wall, "summary": summary, **extra})
        if self.best_score is None or tuple(score) > tuple(self.best_score):
            self.best_score = tuple(score)
            atomic_save(self.best_state(summary), self.run_dir / "best.pt")
        return summary

    def log_figures(self, paths) -> None:
        """The run's figures (PNG paths) as images ``figures/<name>`` at the current frame count (TensorBoard)."""
        for path in paths:
            self.logger.log_image(f"figures/{Path(path).stem}", path, step=self.frames)
        self.logger.flush()

    # ------------------------------------------------------------------ main loop
    def _budget_left(self) -> bool:
        c = self.cfg
        return not ((c.max_frames and self.frames >= c.max_frames)
                    or (c.max_episodes and self.episodes >= c.max_episodes)
                    or (c.max_minutes and self.wall >= 60 * c.max_minutes))

    def _log_episodes(self, batch) -> None:
        for ep in self.finished_episodes(batch):
            self.episodes += 1
            for k, v in ep.items():
                self.logger.log_scalar(f"episode/{k}", v, step=self.episodes)

    def postfix(self, summary: dict) -> dict:
        return {"best": str(self.best_score[0] if self.best_score else None), "upd": self.updates}

    def run(self) -> dict:
        c = self.cfg
        env = self.make_env(self.seed + 1000 * (self.frames // c.frames_per_batch))
        collector = Collector(env, self.policy, frames_per_batch=c.frames_per_batch, total_frames=-1,
                              init_random_frames=max(0, c.init_random_frames - self.frames), device=self.device,
                              auto_register_policy_transforms=False, track_traj_ids=False)
        last_eval = self.frames if self.evals else -c.eval_every_frames
        bar = tqdm(total=c.max_frames or None, initial=self.frames, unit="frame", disable=not self.progress,
                   dynamic_ncols=True, desc=self.desc)
        t_start = time.perf_counter() - self.wall
        summary: dict = {}
        losses: dict = {}
        terms: dict = {}
        term_batches = 0
        try:
            for batch in collector:
                self.frames += batch.numel()
                self._log_episodes(batch)
                self.store(batch)
                for k, v in self.reward_terms(batch).items():
                    terms[k] = terms.get(k, 0.0) + v
                term_batches += 1
                if self.frames >= c.init_random_frames and self.can_update():
                    for _ in range(c.updates_per_batch):
                        losses = self.update_step()
                        self.updates += 1
                self.wall = time.perf_counter() - t_start
                bar.update(batch.numel())
                if self.frames - last_eval >= c.eval_every_frames or not self._budget_left():
                    last_eval = self.frames
                    summary = self.evaluate()
                    for k, v in losses.items():
                        self.logger.log_scalar(f"train/{k}", float(v), step=self.frames)
                    for k, v in terms.items():
                        self.logger.log_scalar(f"train/reward_{k}", float(v) / term_batches, step=self.frames)
                    terms, term_batches = {}, 0
                    self.wall = time.perf_counter() - t_start
                    self._save()
                    bar.set_postfix(self.postfix(summary))
                if not self._budget_left():
                    break
        finally:
            collector.shutdown()
            bar.close()
            self.logger.flush()
        return {"frames": self.frames, "episodes": self.episodes, "updates": self.updates, "wall_s": self.wall,
                "last_eval": summary, "best_score": self.best_score}
