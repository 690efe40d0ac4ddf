"""Run folders: config and JSON results (written atomically), TorchRL CSV logs and reading them back."""
from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path

import numpy as np
import torch
from torchrl.record.loggers import CSVLogger


def _strict(obj):
    """NaN and infinities become ``null``: strict JSON has no such numbers."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_strict(v) for v in obj]
    return obj


def write_json(obj, path: str | os.PathLike) -> None:
    """Strict JSON (non-finite numbers as ``null``), written to a temporary file and renamed into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(_strict(obj), indent=2, default=str, allow_nan=False))
    os.replace(tmp, path)


LOGGERS = ("csv", "tensorboard")


def _tensorboard_logger(log_dir: Path, exp_name: str, purge_step: int | None):
    """TorchRL's ``TensorboardLogger`` whose writer, on resume, tells TensorBoard to drop the events at and after
    ``purge_step`` that the interrupted process wrote after its last checkpoint (``SummaryWriter(purge_step=...)``)."""
    from torch.utils.tensorboard import SummaryWriter
    from torchrl.record.loggers import TensorboardLogger

    class PurgingTensorboardLogger(TensorboardLogger):
        def _create_experiment(self) -> SummaryWriter:
            return SummaryWriter(log_dir=os.path.join(self.log_dir, self.exp_name), purge_step=purge_step)

    return PurgingTensorboardLogger(exp_name=exp_name, log_dir=str(log_dir))


EPISODE_NAMESPACE = "episode/"


class RunLogger:
    """A run's logger: TorchRL's ``CSVLogger`` writing ``run_dir/logs/scalars/<namespace>/<name>.csv`` (rows
    ``step,value``; the figures and resume read it) and, with ``kind="tensorboard"``, TorchRL's
    ``TensorboardLogger`` fed the same scalars and the run's figures as images: ``run_dir/logs/tensorboard`` for
    what is logged against frames (``train/``, ``eval/``, ``figures/``) and ``run_dir/logs/tensorboard/episodes``
    for ``episode/`` (logged against the episode count). Two writers, because a resumed run (``resume_at``: the
    checkpoint's ``{"frames": F, "episodes": E}``) purges each axis from its own step: TensorBoard then shows
    every step once, as the truncated CSV logs do."""

    def __init__(self, run_dir: str | os.PathLike, kind: str = "csv", resume_at: dict | None = None):
        if kind not in LOGGERS:
            raise ValueError(f"logger must be one of {LOGGERS}, got {kind!r}")
        self.csv = CSVLogger(exp_name="logs", log_dir=str(run_dir))
        self.tensorboard = self.tensorboard_episodes = None
        if kind == "tensorboard":
            purge = (lambda axis: None) if resume_at is None else (lambda axis: int(resume_at[axis]) + 1)
            logs = Path(run_dir) / "logs"
            self.tensorboard = _tensorboard_logger(logs, "tensorboard", purge("frames"))
            self.tensorboard_episodes = _tensorboard_logger(logs, "tensorboard/episodes", purge("episodes"))

    def log_scalar(self, name: str, value: float, step: int | None = None) -> None:
        self.csv.log_scalar(name, value, step=step)
        if self.tensorboard is not None:
            writer = self.tensorboard_episodes if name.startswith(EPISODE_NAMESPACE) else self.tensorboard
            writer.log_scalar(name, value, step=step)

    def log_image(self, name: str, png_path: str | os.PathLike, step: int | None = None) -> None:
        """A figure (a PNG, already in the run folder) as a TensorBoard image; nothing for CSV."""
        if self.tensorboard is not None:
            from PIL import Image
            image = np.asarray(Image.open(png_path).convert("RGB"))
            self.tensorboard.experiment.add_image(name, image, global_step=step, dataformats="HWC")

    def flush(self) -> None:
        for writer in (self.tensorboard, self.tensorboard_episodes):
            if writer is not None:
                writer.experiment.flush()


def make_logger(run_dir: str | os.PathLike, kind: str = "csv", resume_at: dict | None = None) -> RunLogger:
    """The run's :class:`RunLogger` (``kind``: one of :data:`LOGGERS`; ``resume_at``: see there)."""
    return RunLogger(run_dir, kind, resume_at)


def scalar_path(run_dir, name: str) -> Path:
    return Path(run_dir) / "logs" / "scalars" / f"{name}.csv"


def read_scalar(run_dir, name: str) -> tuple[list[float], list[float]]:
    """Steps and values of one logged scalar (empty lists if never logged)."""
    path = scalar_path(run_dir, name)
    if not path.exists():
        return [], []
    with open(path) as f:
        rows = [(float(a), float(b)) for a, b in csv.reader(f)]
    return [r[0] for r in rows], [r[1] for r in rows]


def truncate_logs(run_dir, keep_steps: dict[str, float]) -> None:
    """On resume, drop log rows written after the checkpoint: ``keep_steps[namespace]`` is the last
    step to keep for every scalar under ``logs/scalars/<namespace>/``."""
    root = Path(run_dir) / "logs" / "scalars"
    for namespace, last in keep_steps.items():
        for path in (root / namespace).glob("*.csv"):
            with open(path) as f:
                rows = [r for r in csv.reader(f) if r and float(r[0]) <= last]
            with open(path, "w", newline="") as f:
                csv.writer(f).writerows(rows)
