"""Run folders: config, logs, checkpoints (atomic), figures. Resuming reads only the folder."""
from __future__ import annotations

import csv
import json
import os
import shutil
from pathlib import Path

import torch
from torchrl.record.loggers import CSVLogger


def atomic_save(obj, path: str | os.PathLike) -> None:
    """``torch.save`` to a temporary file, then rename: a crash never leaves a half-written file."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def atomic_dump_dir(dump, path: str | os.PathLike) -> None:
    """Write a folder with ``dump(tmp_path)``, then swap it in place of ``path``."""
    path = Path(path)
    tmp, old = path.with_name(path.name + ".tmp"), path.with_name(path.name + ".old")
    shutil.rmtree(tmp, ignore_errors=True)
    dump(str(tmp))
    if path.exists():
        os.replace(path, old)
    os.replace(tmp, path)
    shutil.rmtree(old, ignore_errors=True)


def write_json(obj, path: str | os.PathLike) -> None:
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=str))
    os.replace(tmp, path)


def make_logger(run_dir: str | os.PathLike) -> CSVLogger:
    """TorchRL's CSV logger writing ``run_dir/logs/scalars/<namespace>/<name>.csv`` (rows ``step,value``)."""
    return CSVLogger(exp_name="logs", log_dir=str(run_dir))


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
