"""Import a recipe script (``recipes/<name>.py``) as a module, so tests call its ``main(argv)``; and the check the
bad-input tables share: a run ends in one clear ``error`` line."""
import importlib.util
from pathlib import Path

import pytest

from hhypidrl import cli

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
