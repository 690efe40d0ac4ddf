"""Import a recipe script (``recipes/<name>.py``) as a module, so tests call its ``main(argv)``; the check the
bad-input tables share: a run ends in one clear ``error`` line; and the one the trainers' ``eval_during_warmup``
tests share."""
import importlib.util
from pathlib import Path

import pytest

from hhypidrl import cli
from hhypidrl.runs import read_scalar

RECIPES = Path(__file__).resolve().parents[1] / "recipes"

#: ``sac_followers_per.py`` flags for a training smoke run of seconds (append more ``--set`` values after it)
TINY_TRAINING = ["--set", "max_frames=64", "eval_every_frames=64", "eval_episodes=2", "num_envs=4",
                 "frames_per_batch=32", "hidden=16", "buffer_size=1000", "batch_size=16", "critic_warmup_updates=1"]

#: ``min_time_leader.py`` flags for a min-time table of seconds on the line at ``a_f = 2`` (append ``--table``)
SMALL_TABLE = ["--formation", "line", "--follower-accel", "2", "--episodes", "4", "--speed-steps", "1",
               "--steer-steps", "1", "--bearing-bins", "8", "--dist-bins", "8", "--max-iters", "5", "--no-progress",
               "--device", "cpu"]


def load_recipe(name: str):
    spec = importlib.util.spec_from_file_location(f"recipe_{name}", RECIPES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def one_error_line(mod, argv: list[str], capsys, exit_code: int | None = None) -> str:
    """Run ``mod.main(argv)`` through ``cli.run``; assert it exits non-zero (``exit_code`` if given) with exactly one
    line holding ``error`` and no traceback; return that line (the caller checks what it names)."""
    with pytest.raises(SystemExit) as exit_info:
        cli.run(mod.main, argv)
    captured = capsys.readouterr()
    code = exit_info.value.code
    text = code if isinstance(code, str) else captured.err
    assert code != 0 if exit_code is None else code == exit_code, text
    assert "Traceback" not in text + captured.err
    lines = [line for line in text.splitlines() if "error" in line]
    assert len(lines) == 1, text
    return lines[0]


def check_warmup_evaluations_skipped(train, scalar: str, due: list[int], skipped: list[int]) -> None:
    """``train(eval_during_warmup) -> run folder``, once with and once without: with, the evaluations ``due`` are all
    logged (``scalar``) and the ``skipped`` ones equal the first (the same policy measured again); without, exactly
    those are missing and the rest are the same, so the training is unchanged. One machine, the same computations:
    the tolerance is float32's, for reduction orders that may follow the thread count."""
    runs = {}
    for every in (True, False):
        steps, values = read_scalar(train(every), scalar)
        runs[every] = dict(zip(steps, values))
    assert sorted(runs[True]) == due and sorted(runs[False]) == [s for s in due if s not in skipped]
    for step in skipped:
        assert runs[True][step] == pytest.approx(runs[True][due[0]], rel=1e-5)
    assert runs[False] == pytest.approx({k: v for k, v in runs[True].items() if k in runs[False]}, rel=1e-5)
