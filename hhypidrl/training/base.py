"""The off-policy training loop shared by the leader and the followers.

collect (TorchRL ``Collector``) -> store -> update -> evaluate every ``eval_every_frames`` ->
keep the best policy by evaluation score (what RL Zoo's evaluation callback does) -> checkpoint.

A run folder holds ``config.json``, ``logs/`` (TorchRL ``CSVLogger``; with ``logger="tensorboard"`` also
TorchRL's ``TensorboardLogger``, the same scalars plus the figures as images), ``best.pt`` (the kept policy),
``evals.pt`` (per-evaluation summaries and trajectories, for the figures), ``figures/`` and the
checkpoint. A checkpoint is one unit: generation ``g`` writes ``ckpt/<g>/state.pt`` (learner, counters,
random states, evaluations, the episodes in flight) and ``ckpt/<g>/buffer.pt`` (the filled part of every replay buffer), then
``checkpoint.json`` (the generation, every file's SHA-256) last, by atomic rename: a kill at any moment
leaves the previous generation whole, and resuming reads only what ``checkpoint.json`` names. The kept
``best.pt`` is part of the generation, so it can never be newer than the state it came from. The
trainer holds an exclusive lock on ``.lock`` for its life: a second trainer on the folder is refused. Resuming
restores the collector's carrier, the env's generator and every process generator too, so a run killed anywhere and
resumed is the same run, bit for bit on the same machine (``tests/test_resume_identical.py``).

Budgets are frames, episodes or consecutive evaluations on target; ``max_minutes`` is a safety cap whose
use is reported (the result then depends on the machine's speed). Non-finite losses or weights stop the
run at the last good checkpoint with :class:`TrainingDiverged`.

SIGINT (Ctrl-C) and SIGTERM stop training with :class:`TrainingInterrupted` (a ``KeyboardInterrupt``) whose
message is one line, "interrupted at frame N (SIGINT); the last checkpoint is generation G (frame F); resume
with --resume": a signal that arrives while a checkpoint is being written is held until that checkpoint is
written whole (published ``best.pt`` and ``evals.pt`` included), and the committed generation is checked
against its SHA-256s before it is named. ``hhypidrl.cli.run`` prints the line and exits 130 / 143.
"""
from __future__ import annotations

import fcntl
import json
import math
import os
import random
import shutil
import signal
import sys
import threading
import time
from abc import ABC, abstractmethod
from pathlib import Path

import numpy as np
import torch
from torchrl.collectors import Collector
from tqdm.auto import tqdm

from ..checkpoints import (MAGIC, UPGRADE, CheckpointError, load_checkpoint, save_checkpoint, sha256_file,
                           verify_checkpoint)
from ..config import ConfigError
from ..preflight import check_memory
from ..replay_state import buffer_state, restore_buffer
from ..runs import make_logger, truncate_logs, write_json


class TrainingDiverged(RuntimeError):
    """A loss or a weight became NaN or infinite; the run folder keeps its last good checkpoint."""


class RunFolderBusy(RuntimeError):
    """Another trainer holds the run folder's lock."""


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM (``signum``) asked the process to stop; a ``KeyboardInterrupt``, so code that handles
    Ctrl-C handles SIGTERM alike. The exit code for it is ``128 + signum`` (130, 143)."""

    def __init__(self, signum: int, message: str = ""):
        super().__init__(message or f"interrupted ({signal.Signals(signum).name})")
        self.signum = int(signum)


class TrainingInterrupted(Interrupted):
    """A signal stopped training; the message names the frame, the last checkpoint and how to resume."""


class RunLock:
    """An exclusive ``fcntl`` lock on ``run_dir/.lock`` (released on ``release`` or process exit)."""

    def __init__(self, run_dir: Path):
        run_dir.mkdir(parents=True, exist_ok=True)
        self.path = run_dir / ".lock"
        self._f = open(self.path, "a+")
        try:
            fcntl.flock(self._f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._f.seek(0)
            owner = self._f.read().strip() or "unknown"
            self._f.close()
            raise RunFolderBusy(f"{run_dir} is in use by another trainer ({owner}); wait for it or pick another "
                                "--run-dir") from None
        self._f.seek(0)
        self._f.truncate()
        self._f.write(f"pid {os.getpid()}")
        self._f.flush()

    def release(self) -> None:
        if not self._f.closed:
            fcntl.flock(self._f, fcntl.LOCK_UN)
            self._f.close()


CHECKPOINT = "checkpoint.json"


def committed_checkpoint(run_dir) -> dict:
    """The checkpoint record of a run folder, every file it names checked against its SHA-256."""
    run_dir = Path(run_dir)
    path = run_dir / CHECKPOINT
    if not (run_dir / "config.json").exists():
        raise CheckpointError(f"{run_dir}: not a run folder (no config.json); start the run without --resume")
    if not path.exists():
        if (run_dir / "last.pt").exists():
            raise CheckpointError(f"{run_dir}: written by an older hhypidrl (last.pt + buffer/, no {CHECKPOINT}); "
                                  "it cannot be resumed by this version, start a new run")
        raise CheckpointError(f"{path}: no checkpoint (the run stopped before its first evaluation; start it again "
                              "without --resume)")
    try:
        record = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CheckpointError(f"{path}: not a valid checkpoint record ({err})") from None
    _check_record(record, path)
    for name, file in record["files"].items():
        full = run_dir / file
        if not full.is_file():
            raise CheckpointError(f"{full}: missing ({name} of checkpoint generation {record['generation']})")
        if sha256_file(full) != record["sha256"][name]:
            raise CheckpointError(f"{full}: corrupt (its SHA-256 differs from the one in {path})")
        with open(full, "rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                raise CheckpointError(f"{run_dir}: written by an older hhypidrl (its {name} file {file} is in an old "
                                      f"checkpoint format, which is not opened); convert the run folder once with: "
                                      f"{UPGRADE} {run_dir}")
    return record


def _check_record(record, path: Path) -> None:
    """``checkpoint.json``'s shape: a generation, and relative file names under ``ckpt/`` with their hashes."""
    ok = (isinstance(record, dict) and isinstance(record.get("generation"), int)
          and isinstance(record.get("files"), dict) and isinstance(record.get("sha256"), dict)
          and "state" in record["files"])
    for name, file in (record["files"].items() if ok else ()):
        parts = Path(file).parts if isinstance(file, str) else ()
        ok = ok and len(parts) >= 2 and parts[0] == "ckpt" and ".." not in parts and not Path(file).is_absolute() \
            and isinstance(record["sha256"].get(name), str)
    if not ok:
        raise CheckpointError(f"{path}: not a valid checkpoint record (it must name ckpt/ files and their SHA-256)")


def trainer_state(run_dir) -> dict:
    """The learner state, counters and evaluations of a run folder's committed checkpoint."""
    record = committed_checkpoint(run_dir)
    return load_checkpoint(Path(run_dir) / record["files"]["state"], "trainer")


def _cuda_rng(device: torch.device):
    """The CUDA generators' states when training on a GPU (``None`` on CPU)."""
    return torch.cuda.get_rng_state_all() if device.type == "cuda" else None


def _base_env(env):
    """The batched env under a transformed one (its generator draws the episodes)."""
    return getattr(env, "base_env", env)


def _finite(values) -> bool:
    return all(math.isfinite(float(v)) for v in values)


class OffPolicyTrainer(ABC):
    """Subclasses set ``train_cfg_cls``/``env_cfg_cls`` and implement the hooks below."""

    train_cfg_cls: type
    env_cfg_cls: type
    desc = "SAC"
    CHECKPOINT = CHECKPOINT

    def __init__(self, run_dir, train_cfg=None, env_cfg=None, *, seed: int = 0, device: str = "cpu",
                 resume: bool = False, progress: bool = True, logger: str = "csv"):
        self.run_dir = Path(run_dir)
        if not 0 <= int(seed) < 2 ** 32:
            raise ValueError(f"seed must be in [0, 2**32 - 1], got {seed}")
        if resume:
            record = self._read_record()
            saved = json.loads((self.run_dir / "config.json").read_text())
            train_cfg = self.train_cfg_cls.from_dict(saved["train"])
            env_cfg = self.env_cfg_cls.from_dict(saved["env"])
            seed = saved["seed"]
        elif (self.run_dir / self.CHECKPOINT).exists() or (self.run_dir / "last.pt").exists():
            raise FileExistsError(f"{self.run_dir} already holds a run; pass resume=True (--resume) or pick another "
                                  "folder")
        self.cfg = train_cfg if train_cfg is not None else self.train_cfg_cls()
        self.env_cfg = env_cfg if env_cfg is not None else self.env_cfg_cls()
        check_memory(self.memory_needs(), device)
        self.lock = RunLock(self.run_dir)
        self.seed, self.device, self.progress = int(seed), torch.device(device), progress
        (self.run_dir / "figures").mkdir(exist_ok=True)
        if self.cfg.threads:
            torch.set_num_threads(self.cfg.threads)
        torch.manual_seed(self.seed)
        np.random.seed(self.seed)        # TorchRL's prioritised sampler draws with numpy's global generator
        random.seed(self.seed)           # unused by the loop today; seeded and checkpointed so nothing can leak in
        self.build_learner()
        self.frames = self.episodes = self.updates = self.generation = self.target_streak = 0
        self.wall = 0.0
        self.cpu = 0.0                  # process CPU seconds of training: less load-sensitive than wall time
        self.best_score: tuple | None = None
        self.stopped_by: str | None = None
        self.evals: list[dict] = []
        self._best_pending: dict | None = None
        self._best_file: str | None = None
        self._collector: Collector | None = None
        self._resume_rng: dict | None = None
        self._resume_rollout: dict | None = None
        if resume:
            try:
                self._load(record)
            except BaseException:
                self.lock.release()     # a refused checkpoint leaves the folder free for the next attempt
                raise
        else:
            write_json({"train": self.cfg.to_dict(), "env": self.env_cfg.to_dict(), "seed": self.seed,
                        "device": str(device), "command": " ".join(sys.argv)}, self.run_dir / "config.json")
        self.logger = make_logger(self.run_dir, logger,
                                  {"frames": self.frames, "episodes": self.episodes} if resume else None)

    # ------------------------------------------------------------------ hooks
    @abstractmethod
    def memory_needs(self) -> dict[str, int]:
        """Upper bounds of what the run allocates, ``{"part (fields)": bytes}`` (:mod:`hhypidrl.preflight`), from
        ``self.cfg`` and ``self.env_cfg`` alone: checked against the machine before the run folder is touched."""
        ...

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

    def evaluation_repeats(self) -> bool:
        """Whether an evaluation due now is skipped as measuring the policy of the last one again: with
        ``eval_during_warmup = False``, once an evaluation exists and while the policy has not been updated since
        (``updates <= critic_warmup_updates``; the first policy update is update ``critic_warmup_updates + 1``).
        The loop then checkpoints without evaluating. Every trainer's config declares both fields."""
        c = self.cfg
        return not c.eval_during_warmup and bool(self.evals) and self.updates <= c.critic_warmup_updates

    def target_met(self, summary: dict) -> bool:
        """Whether an evaluation meets the early-stopping target (never, unless a subclass says so)."""
        return False

    @abstractmethod
    def best_state(self, summary: dict) -> dict:
        """What ``best.pt`` holds (small: the policy and what is needed to load it)."""
        ...

    best_kind: str = "leader"

    @abstractmethod
    def learner_state(self) -> dict:
        ...

    @abstractmethod
    def load_learner_state(self, state: dict) -> None:
        ...

    @abstractmethod
    def replay_buffers(self) -> dict:
        """The replay buffers by name (saved and restored with every checkpoint)."""
        ...

    def in_flight_state(self) -> dict:
        """The trainer's own records of the episodes in flight (tensors), saved with every checkpoint so a resumed
        run scores them as the uninterrupted one does; none by default."""
        return {}

    def load_in_flight_state(self, state: dict) -> None:
        """Restore :meth:`in_flight_state`'s output (called after :meth:`make_env` on resume)."""

    def parameters(self):
        """Every learned tensor (checked for NaN/inf before each checkpoint)."""
        state = self.learner_state()
        stack = [state]
        while stack:
            item = stack.pop()
            if isinstance(item, torch.Tensor) and item.is_floating_point():
                yield item
            elif isinstance(item, dict):
                stack.extend(item.values())
            elif isinstance(item, (list, tuple)):
                stack.extend(item)

    BUDGET_FIELDS = ("max_frames", "max_episodes", "max_minutes", "threads", "keep_buffer", "stop_after_evals")

    def extend_budget(self, **budget) -> None:
        """Change the stopping budget (or the thread count) of a (resumed) run; other fields are fixed
        once a run exists: repeating their current value is allowed, changing it is an error."""
        current = self.cfg.to_dict()
        fixed = {k for k in set(budget) - set(self.BUDGET_FIELDS) if current.get(k, object()) != budget[k]}
        if fixed:
            raise ConfigError(f"only {self.BUDGET_FIELDS} can change on resume, got changed {sorted(fixed)}")
        budget = {k: v for k, v in budget.items() if k in self.BUDGET_FIELDS}
        self.cfg = self.cfg.replace(**budget)
        if budget.get("threads"):
            torch.set_num_threads(budget["threads"])
        if self._budget_left():
            self.stopped_by = None
        path = self.run_dir / "config.json"
        saved = json.loads(path.read_text())
        saved["train"].update(budget)
        write_json(saved, path)

    # ------------------------------------------------------------------ checkpoints
    def _read_record(self) -> dict:
        return committed_checkpoint(self.run_dir)

    def _save(self) -> None:
        """Write generation ``g + 1``; ``checkpoint.json`` is written last and is the commit."""
        if not _finite(p.detach().abs().max() for p in self.parameters() if p.numel()):
            raise TrainingDiverged(f"non-finite weights after {self.updates} updates ({self.frames} frames); "
                                   f"{self.run_dir} keeps its last good checkpoint (generation {self.generation})")
        g = self.generation + 1
        gen_dir = self.run_dir / "ckpt" / f"{g:06d}"
        shutil.rmtree(gen_dir, ignore_errors=True)
        gen_dir.mkdir(parents=True)
        files = {"state": f"ckpt/{g:06d}/state.pt"}
        state = {"learner": self.learner_state(), "frames": self.frames, "episodes": self.episodes,
                 "updates": self.updates, "wall": self.wall, "cpu": self.cpu, "best_score": self.best_score,
                 "evals": self.evals,
                 "target_streak": self.target_streak, "stopped_by": self.stopped_by,
                 "torch_rng": torch.get_rng_state(), "numpy_rng": np.random.get_state(),
                 "python_rng": random.getstate(), "cuda_rng": _cuda_rng(self.device)}
        if self._collector is not None:
            state["rollout"] = self._rollout_state(self._collector)
        save_checkpoint(state, self.run_dir / files["state"], "trainer")
        self._at("state")
        finished = self.stopped_by is not None
        # a run stopped by the wall cap keeps its buffer: it has budget left and can be resumed
        if self.stopped_by not in ("max_frames", "max_episodes", "target") or self.cfg.keep_buffer:
            files["buffer"] = f"ckpt/{g:06d}/buffer.pt"
            save_checkpoint({k: buffer_state(rb) for k, rb in self.replay_buffers().items()},
                            self.run_dir / files["buffer"], "buffer")
            self._at("buffer")
        if self._best_pending is not None:
            self._best_file = f"ckpt/best-{g:06d}.pt"
            save_checkpoint(self._best_pending, self.run_dir / self._best_file, self.best_kind)
            self._best_pending = None
            self._at("best")
        if self._best_file:
            files["best"] = self._best_file
        record = {"generation": g, "frames": self.frames, "updates": self.updates, "episodes": self.episodes,
                  "finished": finished, "stopped_by": self.stopped_by, "files": files,
                  "sha256": {k: sha256_file(self.run_dir / f) for k, f in files.items()}}
        write_json(record, self.run_dir / self.CHECKPOINT)
        self._at("commit")
        self.generation = g
        self._publish(record)
        self._at("published")

    SAVE_STAGES = ("state", "buffer", "best", "commit", "best.pt", "evals.pt", "published")

    def _at(self, stage: str) -> None:
        """Called after each write of a checkpoint (``SAVE_STAGES``); tests kill the process here."""

    def _publish(self, record: dict) -> None:
        """Derived copies for users (``best.pt``, ``evals.pt``) and removal of superseded generations."""
        if "best" in record["files"]:
            src = self.run_dir / record["files"]["best"]
            tmp = self.run_dir / "best.pt.tmp"
            shutil.copyfile(src, tmp)
            os.replace(tmp, self.run_dir / "best.pt")
            self._at("best.pt")
        tmp = self.run_dir / "evals.pt.tmp"
        torch.save(self.evals, tmp)
        os.replace(tmp, self.run_dir / "evals.pt")
        self._at("evals.pt")
        keep = {Path(f).parts[1] for f in record["files"].values()}
        for old in (self.run_dir / "ckpt").iterdir():
            if old.name not in keep:
                shutil.rmtree(old) if old.is_dir() else old.unlink()

    def _rollout_state(self, collector: Collector) -> dict:
        """What decides the next batches besides the learner and the buffers: the collector's carrier (the
        in-flight episodes, as the env and its transforms left them), the env's generator (the next episodes'
        starts and noise) and the trainer's :meth:`in_flight_state`."""
        return {"carrier": collector._carrier.clone(), "env_rng": _base_env(collector.env).rng.get_state(),
                "trainer": self.in_flight_state()}

    def _restore_rollout(self, collector: Collector, saved: dict) -> None:
        """Put the saved in-flight episodes into a fresh collector (same keys and shapes, or a clear error)."""
        carrier, saved_carrier = collector._carrier, saved["carrier"]
        missing = sorted(map(str, set(carrier.keys(True, True)) - set(saved_carrier.keys(True, True))))
        if missing:
            raise CheckpointError(f"{self.run_dir}: the checkpoint's in-flight episodes lack {missing}, which this "
                                  "trainer's env holds: the run folder was written by another version; start a new run")
        for key, value in saved_carrier.items(True, True):     # the last step's policy outputs too, as they were
            old = carrier.get(key, None)
            if old is not None and (value.shape != old.shape or value.dtype != old.dtype):
                raise CheckpointError(f"{self.run_dir}: in-flight entry {key!r} is {tuple(value.shape)} "
                                      f"{value.dtype}, this env's is {tuple(old.shape)} {old.dtype}")
            carrier.set(key, value.to(carrier.device if old is None else old.device))
        _base_env(collector.env).rng.set_state(saved["env_rng"])
        self.load_in_flight_state(saved["trainer"])

    @staticmethod
    def _set_rng(saved: dict) -> None:
        """Restore the process's generators (torch, NumPy, Python, CUDA) from a checkpoint."""
        torch.set_rng_state(saved["torch_rng"])
        np.random.set_state(saved["numpy_rng"])
        if saved.get("python_rng") is not None:
            version, internal, gauss = saved["python_rng"]
            random.setstate((version, tuple(internal), gauss))
        if saved.get("cuda_rng") is not None and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(saved["cuda_rng"])

    def _load(self, record: dict) -> None:
        state = load_checkpoint(self.run_dir / record["files"]["state"], "trainer")
        self.load_learner_state(state["learner"])
        self.frames, self.episodes, self.updates = state["frames"], state["episodes"], state["updates"]
        self.wall, self.best_score, self.evals = state["wall"], state["best_score"], state["evals"]
        self.cpu = state.get("cpu", 0.0)                 # checkpoints from before it was kept
        self.target_streak, self.stopped_by = state["target_streak"], state["stopped_by"]
        self.generation = record["generation"]
        self._resume_rng = {k: state.get(k) for k in ("torch_rng", "numpy_rng", "python_rng", "cuda_rng")}
        self._resume_rollout = state.get("rollout")     # absent in checkpoints from before it was kept
        self._set_rng(self._resume_rng)
        self._best_file = record["files"].get("best")
        if self._best_file:             # published as best.pt below: whole and of this trainer's kind
            verify_checkpoint(self.run_dir / self._best_file, self.best_kind)
        if "buffer" in record["files"]:
            path = self.run_dir / record["files"]["buffer"]
            saved = load_checkpoint(path, "buffer")
            buffers = self.replay_buffers()
            if set(saved) != set(buffers):
                raise CheckpointError(f"{path}: holds buffers {sorted(saved)}, this trainer has {sorted(buffers)}")
            for name, rb in buffers.items():
                try:
                    restore_buffer(rb, saved[name])
                except (KeyError, TypeError, AttributeError, RuntimeError) as err:
                    raise CheckpointError(f"{path}: buffer {name!r} cannot be restored ({type(err).__name__}: "
                                          f"{str(err).splitlines()[0] if str(err) else ''})") from None
        self._buffer_dropped = "buffer" not in record["files"]
        self._publish(record)   # a best.pt newer than the checkpoint (killed before the commit) is put back
        truncate_logs(self.run_dir, {"episode": self.episodes, "train": self.frames, "eval": self.frames})
        print(f"resumed {self.run_dir} from checkpoint generation {self.generation}: {self.frames} frames, "
              f"{self.updates} updates, {self.episodes} episodes, best score {self.best_score}"
              + (f" (finished: {self.stopped_by})" if self.stopped_by else ""))

    # ------------------------------------------------------------------ evaluation
    def evaluate(self) -> dict:
        summary, score, extra = self.evaluate_policy()
        for k, v in summary.items():
            if isinstance(v, (int, float)):
                self.logger.log_scalar(f"eval/{k}", v, step=self.frames)
        self.logger.log_scalar("eval/wall_s", self.wall, step=self.frames)
        self.logger.log_scalar("eval/cpu_s", self.cpu, step=self.frames)
        self.logger.log_scalar("eval/updates", self.updates, step=self.frames)
        self.evals.append({"frames": self.frames, "episodes": self.episodes, "updates": self.updates,
                           "wall": self.wall, "summary": summary, **extra})
        if self.best_score is None or tuple(score) > tuple(self.best_score):
            self.best_score = tuple(score)
            self._best_pending = self.best_state(summary)
        self.target_streak = self.target_streak + 1 if self.target_met(summary) else 0
        return summary

    def log_figures(self, paths) -> None:
        """The run's figures (PNG paths) as images ``figures/<name>`` at the current frame count (TensorBoard)."""
        for path in paths:
            self.logger.log_image(f"figures/{Path(path).stem}", path, step=self.frames)
        self.logger.flush()

    # ------------------------------------------------------------------ main loop
    def _budget_left(self) -> bool:
        """Sets ``stopped_by`` to what ended the run, if anything did."""
        c = self.cfg
        stop_evals = getattr(c, "stop_after_evals", 0)
        for name, hit in (("max_frames", c.max_frames and self.frames >= c.max_frames),
                          ("max_episodes", c.max_episodes and self.episodes >= c.max_episodes),
                          ("target", stop_evals and self.target_streak >= stop_evals),
                          ("max_minutes", c.max_minutes and self.wall >= 60 * c.max_minutes)):
            if hit:
                self.stopped_by = name
                return False
        self.stopped_by = None
        return True

    def _log_episodes(self, batch) -> None:
        for ep in self.finished_episodes(batch):
            self.episodes += 1
            for k, v in ep.items():
                self.logger.log_scalar(f"episode/{k}", v, step=self.episodes)

    def postfix(self, summary: dict) -> dict:
        return {"best": str(self.best_score[0] if self.best_score else None), "upd": self.updates}

    def _result(self, summary: dict) -> dict:
        return {"frames": self.frames, "episodes": self.episodes, "updates": self.updates, "wall_s": self.wall,
                "cpu_s": self.cpu, "last_eval": summary, "best_score": self.best_score, "stopped_by": self.stopped_by}

    def run(self) -> dict:
        """Train until the budget is spent; returns counters, the last evaluation and ``stopped_by``.

        SIGINT and SIGTERM end it with :class:`TrainingInterrupted` (see the module docstring)."""
        self._saving, self._held_signal = False, None
        previous = self._catch_stop_signals()
        try:
            return self._run()
        except KeyboardInterrupt as err:
            raise self._interrupted(getattr(err, "signum", signal.SIGINT)) from None
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            self.lock.release()

    # ------------------------------------------------------------------ signals
    def _catch_stop_signals(self) -> dict:
        """Route SIGINT and SIGTERM to :meth:`_on_stop_signal` (main thread only; a signal the process was
        started ignoring, as ``nohup`` or a shell's background job do, stays ignored). Returns what to restore."""
        if threading.current_thread() is not threading.main_thread():
            return {}
        previous = {}
        for sig in STOP_SIGNALS:
            handler = signal.getsignal(sig)
            if handler is signal.SIG_IGN:
                continue
            previous[sig] = signal.SIG_DFL if handler is None else handler
            signal.signal(sig, self._on_stop_signal)
        return previous

    def _on_stop_signal(self, signum, frame) -> None:
        """Record the signal; the loop stops at its next safe point (:meth:`_check_stop`). Raising here, at an
        arbitrary bytecode, can land inside a library's context manager whose cleanup then fails in its own way
        (measured: TorchRL's ``set_exploration_type`` turned it into a ``RuntimeError``, exit 1). A second signal
        while the first waits, outside a checkpoint write, stops at once."""
        if self._held_signal is not None and not self._saving:
            raise Interrupted(signum)
        self._held_signal = signum

    def _check_stop(self) -> None:
        """Stop here if a signal came: between updates, batches and before a checkpoint is begun."""
        if self._held_signal is not None:
            raise Interrupted(self._held_signal)

    def _checkpoint(self) -> None:
        """:meth:`_save` with SIGINT and SIGTERM held until the generation is written and published whole."""
        self._saving = True
        try:
            self._save()
        finally:
            self._saving = False
        if self._held_signal is not None:
            raise Interrupted(self._held_signal)

    def _interrupted(self, signum: int) -> TrainingInterrupted:
        """The one-line report of an interruption, after checking the committed checkpoint it names."""
        at = f"interrupted at frame {self.frames} ({signal.Signals(signum).name})"
        if not (self.run_dir / self.CHECKPOINT).exists():
            return TrainingInterrupted(signum, f"{at}, before the first checkpoint (written at the first "
                                               "evaluation); start the run again without --resume")
        try:
            record = committed_checkpoint(self.run_dir)
        except CheckpointError as err:
            return TrainingInterrupted(signum, f"{at}; the last checkpoint cannot be resumed: {err}")
        return TrainingInterrupted(signum, f"{at}; the last checkpoint is generation {record['generation']} "
                                           f"(frame {record['frames']}); resume with --resume")

    def _run(self) -> dict:
        c = self.cfg
        if not self._budget_left():
            print(f"{self.run_dir}: already finished ({self.stopped_by}); nothing to train")
            return self._result(self.evals[-1]["summary"] if self.evals else {})
        if getattr(self, "_buffer_dropped", False):
            raise CheckpointError(f"{self.run_dir}: the run finished with keep_buffer=false, so its replay buffer was "
                                  "not kept and it cannot be extended; start a new run (with --set keep_buffer=true "
                                  "to extend it later)")
        env = self.make_env(self.seed + 1000 * (self.frames // c.frames_per_batch))
        collector = Collector(env, self.policy, frames_per_batch=c.frames_per_batch, total_frames=-1,
                              init_random_frames=max(0, c.init_random_frames - self.frames), device=self.device,
                              auto_register_policy_transforms=False, track_traj_ids=False)
        if self._resume_rollout is not None:    # the same run: the episodes in flight at the checkpoint go on
            self._restore_rollout(collector, self._resume_rollout)
        if self._resume_rng is not None:        # after the collector's own reset, which draws from them
            self._set_rng(self._resume_rng)
        self._resume_rollout = self._resume_rng = None
        self._collector = collector
        last_eval = self.frames if self.evals else -c.eval_every_frames
        bar = tqdm(total=c.max_frames or None, initial=self.frames, unit="frame", disable=not self.progress,
                   dynamic_ncols=True, desc=self.desc)
        t_start, c_start = time.perf_counter() - self.wall, time.process_time() - self.cpu

        def clock() -> tuple[float, float]:
            return time.perf_counter() - t_start, time.process_time() - c_start
        summary: dict = {}
        losses: dict = {}
        terms: dict = {}
        term_batches = 0
        try:
            for batch in collector:
                self._check_stop()
                self.frames += batch.numel()
                self._log_episodes(batch)
                self.store(batch)
                for k, v in self.reward_terms(batch).items():
                    terms[k] = terms.get(k, 0.0) + v
                term_batches += 1
                if self.frames >= c.init_random_frames and self.can_update():
                    for _ in range(c.updates_per_batch):
                        self._check_stop()
                        losses = self.update_step()
                        self.updates += 1
                    if not _finite(losses.values()):
                        bad = sorted(k for k, v in losses.items() if not math.isfinite(float(v)))
                        raise TrainingDiverged(
                            f"non-finite {', '.join(bad)} at update {self.updates} ({self.frames} frames); "
                            f"{self.run_dir} keeps its last good checkpoint (generation {self.generation}): lower "
                            "the learning rates or check the config")
                self.wall, self.cpu = clock()
                bar.update(batch.numel())
                budget_left = self._budget_left()
                if self.frames - last_eval >= c.eval_every_frames or not budget_left:
                    last_eval = self.frames
                    if not (budget_left and self.evaluation_repeats()):
                        summary = self.evaluate()
                    for k, v in losses.items():
                        self.logger.log_scalar(f"train/{k}", float(v), step=self.frames)
                    for k, v in terms.items():
                        self.logger.log_scalar(f"train/reward_{k}", float(v) / term_batches, step=self.frames)
                    terms, term_batches = {}, 0
                    self.wall, self.cpu = clock()
                    budget_left = self._budget_left()
                    self._check_stop()
                    self._checkpoint()
                    bar.set_postfix(self.postfix(summary))
                if not budget_left:
                    break
        finally:
            self._collector = None
            collector.shutdown()
            bar.close()
            self.logger.flush()
        return self._result(summary)
