"""Run folders: config and JSON results (written atomically), TorchRL CSV logs and reading them back."""
from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path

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
