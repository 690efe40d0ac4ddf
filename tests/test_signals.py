"""Signals and exit codes (issue 22 item 4): SIGINT and SIGTERM during training end with one line naming the
frame, the last checkpoint generation and ``--resume`` (exit 130 / 143), after the checkpoint being written is
finished; ``--resume`` then continues; a refused ``--resume`` exits 2; ``cli.run`` maps the rest."""
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from _recipes import RECIPES, load_recipe

from hhypidrl import cli
from hhypidrl.config import LeaderSACConfig
from hhypidrl.training.base import Interrupted, TrainingInterrupted, committed_checkpoint
from hhypidrl.training.leader import LeaderTrainer

REPO = RECIPES.parent
#: a checkpoint after every 32-frame batch, and a budget it never reaches: only a signal ends it
SETTINGS = ["max_frames=1000000", "eval_every_frames=32", "eval_episodes=1", "init_random_frames=32", "num_envs=4",
            "frames_per_batch=32", "updates_per_batch=1", "hidden=16", "buffer_size=1000", "batch_size=16",
            "stop_after_evals=0", "max_minutes=0", "threads=1"]
LINE = re.compile(r"^interrupted at frame (\d+) \((SIGINT|SIGTERM)\); the last checkpoint is generation (\d+) "
                  r"\(frame (\d+)\); resume with --resume$")

def _default_signals():
    """The child starts with Python's own SIGINT handling even if this process was started ignoring SIGINT."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _generation(run: Path) -> int:
    path = run / "checkpoint.json"
    return json.loads(path.read_text())["generation"] if path.exists() else 0


def _wait_for(proc: subprocess.Popen, run: Path, generation: int) -> None:
    deadline = time.monotonic() + 120
    while _generation(run) < generation:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, f"no checkpoint generation {generation} within 120 s"
        time.sleep(0.02)


def _one_line(err: str) -> re.Match:
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if "interrupted" in line]
    assert len(lines) == 1, err
    match = LINE.match(lines[0])
    assert match, lines[0]
    return match


def _lock_is_free(run: Path) -> bool:
    import fcntl
    with open(run / ".lock", "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return False
        fcntl.flock(f, fcntl.LOCK_UN)
    return True


def _start(args: list[str], cwd: Path) -> subprocess.Popen:
    """The recipe as from the command line (``cli.run`` under ``__main__``), in a child process of its own."""
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, str(RECIPES / "sac_leader.py"), *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_default_signals)


def _stop(proc: subprocess.Popen, sig) -> tuple[str, str]:
    try:
        proc.send_signal(sig)
        return proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def test_sigint_then_resume_then_sigterm(tmp_path):
    run = tmp_path / "run"
    proc = _start(["--run-dir", str(run), "--no-progress", "--set", *SETTINGS], tmp_path)
    _wait_for(proc, run, 1)                                         # the first checkpoint is written
    out, err = _stop(proc, signal.SIGINT)
    assert proc.returncode == 130, (out, err)
    assert _lock_is_free(run)                                       # the run has let go of the folder
    record = committed_checkpoint(run)                              # whole: every file matches its SHA-256
    assert (run / "best.pt").read_bytes() == (run / record["files"]["best"]).read_bytes()
    frame, name, gen, ckpt_frame = _one_line(err).groups()
    assert name == "SIGINT" and int(gen) == record["generation"] >= 1
    assert int(ckpt_frame) == record["frames"] <= int(frame)
    proc = _start(["--run-dir", str(run), "--resume", "--no-progress"], tmp_path)
    _wait_for(proc, run, record["generation"] + 1)                  # --resume trains on
    out, err = _stop(proc, signal.SIGTERM)
    assert proc.returncode == 143, (out, err)
    assert f"from checkpoint generation {gen}: {ckpt_frame} frames" in out
    frame2, name2, gen2, ckpt_frame2 = _one_line(err).groups()
    assert name2 == "SIGTERM" and int(gen2) > int(gen) and int(ckpt_frame2) > int(ckpt_frame)
    assert committed_checkpoint(run)["generation"] == int(gen2)


# ------------------------------------------------------------------ in process: the held signal, the handlers
@pytest.fixture(autouse=True)
def default_stop_handlers():
    """The suite may run as a background job, which starts with SIGINT ignored (and the trainer rightly leaves an
    ignored signal alone): give these tests the handlers a foreground process has, and put the old ones back."""
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    yield
    for sig, handler in before.items():
        signal.signal(sig, handler)


TINY = LeaderSACConfig(num_envs=4, frames_per_batch=32, updates_per_batch=1, init_random_frames=32, max_frames=320,
                       max_minutes=0.0, batch_size=16, buffer_size=1000, eval_every_frames=32, eval_episodes=1,
                       hidden=16, stop_after_evals=0)


def _kill_self(sig):
    """Signal this process, but only while a trainer's handler is in place (never the test runner itself)."""
    assert signal.getsignal(sig).__name__ == "_on_stop_signal"
    os.kill(os.getpid(), sig)


@pytest.mark.parametrize("stage", ["state", "commit", "best.pt"])
def test_a_signal_during_a_checkpoint_waits_until_it_is_whole(tmp_path, monkeypatch, stage):
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    real = LeaderTrainer.evaluate_policy

    def improving(self):                                            # every evaluation writes a new best
        summary, _, extra = real(self)
        return summary, (self.frames,), extra

    def at(self, name):
        if name == stage and self.frames == 64:                     # writing generation 2
            _kill_self(signal.SIGTERM)
    monkeypatch.setattr(LeaderTrainer, "evaluate_policy", improving)
    monkeypatch.setattr(LeaderTrainer, "_at", at)
    trainer = LeaderTrainer(tmp_path / "run", TINY, progress=False)
    with pytest.raises(TrainingInterrupted) as info:
        trainer.run()
    assert info.value.signum == signal.SIGTERM and isinstance(info.value, KeyboardInterrupt)
    assert str(info.value) == ("interrupted at frame 64 (SIGTERM); the last checkpoint is generation 2 (frame 64); "
                               "resume with --resume")
    record = committed_checkpoint(tmp_path / "run")
    assert record["generation"] == 2
    run = tmp_path / "run"
    assert (run / "best.pt").read_bytes() == (run / record["files"]["best"]).read_bytes()
    assert sorted(p.name for p in (run / "ckpt").iterdir()) == sorted({f.split("/")[1] for f in record["files"].values()})
    assert {sig: signal.getsignal(sig) for sig in before} == before   # the handlers are put back
    monkeypatch.undo()
    resumed = LeaderTrainer(run, resume=True, progress=False)       # and the folder is free
    assert resumed.generation == 2 and resumed.frames == 64


def test_a_signal_between_checkpoints_names_the_last_one(tmp_path, monkeypatch):
    real = LeaderTrainer.evaluate_policy

    def evaluate(self):
        if self.frames == 96:                                       # after generation 2, before generation 3
            _kill_self(signal.SIGINT)
        return real(self)
    monkeypatch.setattr(LeaderTrainer, "evaluate_policy", evaluate)
    with pytest.raises(TrainingInterrupted, match=r"^interrupted at frame 96 \(SIGINT\); the last checkpoint is "
                                                  r"generation 2 \(frame 64\); resume with --resume$"):
        LeaderTrainer(tmp_path / "run", TINY, progress=False).run()


def test_a_signal_before_the_first_checkpoint(tmp_path, monkeypatch):
    real = LeaderTrainer.evaluate_policy
    monkeypatch.setattr(LeaderTrainer, "evaluate_policy", lambda self: (_kill_self(signal.SIGTERM), real(self))[1])
    with pytest.raises(TrainingInterrupted, match=r"^interrupted at frame 32 \(SIGTERM\), before the first "
                                                  r"checkpoint .*start the run again without --resume$"):
        LeaderTrainer(tmp_path / "run", TINY, progress=False).run()
    monkeypatch.undo()
    LeaderTrainer(tmp_path / "run", TINY.replace(max_frames=32), progress=False).run()   # as it says


# ------------------------------------------------------------------ cli.run's exit codes
def _exit(main, capsys) -> tuple[int, str]:
    with pytest.raises(SystemExit) as info:
        cli.run(main, [])
    return info.value.code, capsys.readouterr().err


def test_cli_exit_codes(capsys):
    def raising(exc):
        def main(argv):
            raise exc
        return main

    assert _exit(raising(KeyboardInterrupt()), capsys) == (130, "interrupted (SIGINT)\n")
    assert _exit(raising(Interrupted(signal.SIGTERM)), capsys) == (143, "interrupted (SIGTERM)\n")
    assert _exit(raising(SystemExit("error: --resume continues x; these differ: y")), capsys) == (
        2, "error: --resume continues x; these differ: y\n")
    assert _exit(raising(FileExistsError("runs/x already holds a run")), capsys) == (
        2, "error: runs/x already holds a run\n")
    assert _exit(lambda argv: {"target_met": False}, capsys)[0] == 1
    cli.run(lambda argv: {"target_met": True}, [])                  # 0: returns
    with pytest.raises(SystemExit) as info:                         # argparse's usage errors stay 2
        cli.run(load_recipe("sac_leader").main, ["--seed", "x"])
    assert info.value.code == 2


def test_cli_turns_sigterm_into_one_line(capsys):
    before = signal.getsignal(signal.SIGTERM)
    if before is not signal.SIG_DFL:
        pytest.skip("SIGTERM is handled by the test runner")

    def main(argv):
        assert signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)                                               # the handler raises before this ends
    assert _exit(main, capsys) == (143, "interrupted (SIGTERM)\n")
    assert signal.getsignal(signal.SIGTERM) is before


def test_refused_resume_exits_2(tmp_path, capsys):
    run, empty = tmp_path / "run", tmp_path / "empty"
    LeaderTrainer(run, TINY.replace(max_frames=32), progress=False).run()
    empty.mkdir()
    recipe = load_recipe("sac_leader")
    for folder, argv, needle in ((run, ["--preset", "paper"], "these differ: train "),
                                 (run, ["--seed", "3"], "these differ: --seed 3 (the run has seed 0)"),
                                 (empty, [], "not a run folder")):
        with pytest.raises(SystemExit) as info:
            cli.run(recipe.main, ["--resume", "--run-dir", str(folder), "--no-progress", *argv])
        err = capsys.readouterr().err
        lines = [line for line in err.splitlines() if "error" in line]
        assert info.value.code == 2 and len(lines) == 1 and needle in lines[0], err
