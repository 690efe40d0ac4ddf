"""Studies: a grid of config overrides expanded to runs, each run a Ray task with its own folder.

A study folder holds ``study.json`` (the runs and their parameters) and one folder per run:
``<study>/<run_name>/result.json`` is written (atomically) when the run has finished, next to
whatever the task writes there (e.g. a training run folder). Rerunning a study skips every run
whose ``result.json`` exists; a run that was interrupted is started again with the same folder,
so a task that resumes from its own checkpoint there (``OffPolicyTrainer(resume=True)``) picks up
where it stopped. Local Ray by default (``address=None``), a cluster with ``address``.
"""
from __future__ import annotations

import itertools
import json
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from .checkpoints import CheckpointError
from .runs import write_json

RESULT = "result.json"
Task = Callable[[dict, Path], dict]


@dataclass(frozen=True)
class Run:
    """One run of a study: a folder name and the merged overrides handed to the task."""

    name: str
    params: dict = field(default_factory=dict)


def grid(*axes: Sequence[tuple[str, dict]], sep: str = "_") -> list[Run]:
    """Cartesian product of axes, each a sequence of ``(label, overrides)``.

    A run's name joins its labels with ``sep``; its params merge the overrides in axis order
    (a later axis wins on a shared key).
    """
    runs = []
    for combo in itertools.product(*axes):
        params: dict = {}
        for _, overrides in combo:
            params.update(overrides)
        runs.append(Run(sep.join(label for label, _ in combo), params))
    return runs


@dataclass
class StudyOutcome:
    """``results[name]``: every finished run's result (``skipped``: finished before this call);
    ``failed[name]``: the error text of runs that raised (their folders are kept for a retry)."""

    results: dict[str, dict]
    skipped: list[str]
    failed: dict[str, str]
    wall_s: float


def _execute(task: Task, params: dict, run_dir: str, threads: int) -> dict:
    """Body of one Ray task: run ``task`` in its folder with ``threads`` torch threads, then write
    ``result.json``."""
    import torch
    torch.set_num_threads(threads)
    path = Path(run_dir)
    path.mkdir(parents=True, exist_ok=True)
    result = task(params, path)
    write_json(result, path / RESULT)
    return result


def read_result(run_dir: str | Path) -> dict | None:
    """The run's ``result.json``, or ``None`` if it has not finished (JSON only: a study folder's files are never
    unpickled; Ray's cloudpickle only carries the task from this process to its workers)."""
    path = Path(run_dir) / RESULT
    if not path.exists():
        return None
    try:
        result = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise CheckpointError(f"{path}: not a readable run result ({err}); delete it to run that run again") from None
    if not isinstance(result, dict):
        raise CheckpointError(f"{path}: not a run result (a JSON {type(result).__name__}, not an object); delete it "
                              "to run that run again")
    return result


def run_study(study_dir: str | Path, runs: Sequence[Run], task: Task, *, address: str | None = None,
              num_cpus: int | None = None, cpus_per_run: float = 1.0, threads: int = 1,
              on_result: Callable[[str, dict], Any] | None = None) -> StudyOutcome:
    """Run every unfinished run of a study as a Ray task ``task(params, run_dir) -> dict``.

    ``task`` must be picklable (a module-level function; a script's functions are shipped by value).
    ``num_cpus`` caps a local Ray (default: all cores); ``address`` joins a running cluster instead.
    ``on_result(name, result)`` is called as each run finishes. Ray is started here only if it is
    not running, and stopped again if it was started here.
    """
    study_dir = Path(study_dir).resolve()
    names = [r.name for r in runs]
    if len(set(names)) != len(names):
        raise ValueError(f"run names must be unique, got duplicates {sorted({n for n in names if names.count(n) > 1})}")
    study_dir.mkdir(parents=True, exist_ok=True)
    write_json({"runs": [{"name": r.name, "params": r.params} for r in runs]}, study_dir / "study.json")
    t0 = time.perf_counter()
    results: dict[str, dict] = {}
    for r in runs:
        done = read_result(study_dir / r.name)
        if done is not None:
            results[r.name] = done
    skipped = list(results)
    todo = [r for r in runs if r.name not in results]
    failed: dict[str, str] = {}
    if todo:
        failed = _run_remote(study_dir, todo, task, address, num_cpus, cpus_per_run, threads, results, on_result)
    return StudyOutcome(results={n: results[n] for n in names if n in results}, skipped=skipped, failed=failed,
                        wall_s=time.perf_counter() - t0)


def _run_remote(study_dir: Path, todo: Sequence[Run], task: Task, address, num_cpus, cpus_per_run, threads,
                results: dict, on_result) -> dict[str, str]:
    import ray
    from ray import cloudpickle

    module = sys.modules.get(task.__module__)
    if module is not None and not task.__module__.startswith("hhypidrl"):
        cloudpickle.register_pickle_by_value(module)
    started = not ray.is_initialized()
    if started:
        kwargs = {"address": address} if address else {"num_cpus": num_cpus, "object_store_memory": 100 * 2 ** 20}
        ray.init(include_dashboard=False, log_to_driver=True, configure_logging=False, **kwargs)
    failed: dict[str, str] = {}
    try:
        remote = ray.remote(_execute).options(num_cpus=cpus_per_run, max_retries=0)
        pending = {remote.remote(task, r.params, str(study_dir / r.name), threads): r.name for r in todo}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            name = pending.pop(ready[0])
            try:
                results[name] = ray.get(ready[0])
            except Exception as err:
                text = traceback.format_exc()
                (study_dir / name).mkdir(parents=True, exist_ok=True)
                (study_dir / name / "error.txt").write_text(text)
                cause = getattr(err, "cause", err)              # Ray wraps the task's exception
                # a refused checkpoint is one line (the traceback stays in error.txt)
                failed[name] = f"{type(cause).__name__}: {cause}" if isinstance(cause, CheckpointError) else text
                continue
            if on_result is not None:
                on_result(name, results[name])
    finally:
        if started:
            ray.shutdown()
    return failed
