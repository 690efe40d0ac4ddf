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


class RunLogger:
    """A run's logger: TorchRL's ``CSVLogger`` writing ``run_dir/logs/scalars/<namespace>/<name>.csv`` (rows
    ``step,value``; the figures and resume read it) and, with ``kind="tensorboard"``, TorchRL's
    ``TensorboardLogger`` in ``run_dir/logs/tensorboard`` fed the same scalars and the run's figures as images."""

    def __init__(self, run_dir: str | os.PathLike, kind: str = "csv"):
        if kind not in LOGGERS:
            raise ValueError(f"logger must be one of {LOGGERS}, got {kind!r}")
        self.csv = CSVLogger(exp_name="logs", log_dir=str(run_dir))
        self.tensorboard = None
        if kind == "tensorboard":
            from torchrl.record.loggers import TensorboardLogger
            self.tensorboard = TensorboardLogger(exp_name="tensorboard", log_dir=str(Path(run_dir) / "logs"))

    def log_scalar(self, name: str, value: float, step: int | None = None) -> None:
        self.csv.log_scalar(name, value, step=step)
        if self.tensorboard is not None:
            self.tensorboard.log_scalar(name, value, step=step)

    def log_image(self, name: str, png_path: str | os.PathLike, step: int | None = None) -> None:
        """A figure (a PNG, already in the run folder) as a TensorBoard image; nothing for CSV."""
        if self.tensorboard is not None:
            from PIL import Image
            image = np.asarray(Image.open(png_path).convert("RGB"))
            self.tensorboard.experiment.add_image(name, image, global_step=step, dataformats="HWC")

    def flush(self) -> None:
        if self.tensorboard is not None:
            self.tensorboard.experiment.flush()


def make_logger(run_dir: str | os.PathLike, kind: str = "csv") -> RunLogger:
    """The run's :class:`RunLogger` (``kind``: one of :data:`LOGGERS`)."""
    return RunLogger(run_dir, kind)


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
