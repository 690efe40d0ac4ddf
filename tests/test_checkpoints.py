"""Checkpoints as one unit: kills at every write stage, integrity and kind checks, the run-folder lock,
non-finite guards, finished runs, and the filled-part replay-buffer state."""
import json
import math
import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from hhypidrl.agents.per import make_per_buffer
from hhypidrl.checkpoints import CheckpointError, load_checkpoint, save_checkpoint, upgrade_file
from hhypidrl.config import LeaderSACConfig
from hhypidrl.replay_state import buffer_state, restore_buffer
from hhypidrl.training.base import OffPolicyTrainer, RunFolderBusy, TrainingDiverged, committed_checkpoint
from hhypidrl.training.leader import LeaderTrainer

TINY = LeaderSACConfig(num_envs=4, frames_per_batch=32, updates_per_batch=1, init_random_frames=32, max_frames=256,
                       max_minutes=0.0, batch_size=16, buffer_size=1000, eval_every_frames=64, eval_episodes=2,
                       hidden=16, stop_after_evals=0)


class Killed(BaseException):
    """Stands for a kill: not an ``Exception``, so nothing on the way out handles it."""


def _kill_at(stage: str, seen: dict):
    """An ``_at`` hook that kills at the first ``stage`` of a checkpoint after the first one."""
    def at(self, name):
        writing = self.generation + (name in ("state", "buffer", "best", "commit"))  # before the commit: g - 1
        if name == stage and writing >= 2:
            seen["writing"] = writing
            raise Killed(stage)
    return at


@pytest.mark.parametrize("stage", OffPolicyTrainer.SAVE_STAGES)
def test_kill_at_every_write_stage_resumes_from_a_whole_checkpoint(tmp_path, monkeypatch, stage):
    run, seen = tmp_path / "run", {}
    real = LeaderTrainer.evaluate_policy

    def improving(self):                                                 # every evaluation keeps a new best.pt
        summary, _, extra = real(self)
        return summary, (self.frames,), extra

    monkeypatch.setattr(LeaderTrainer, "evaluate_policy", improving)
    monkeypatch.setattr(LeaderTrainer, "_at", _kill_at(stage, seen))
    with pytest.raises(Killed):
        LeaderTrainer(run, TINY, seed=0, progress=False).run()
    monkeypatch.undo()
    record = committed_checkpoint(run)
    committed = seen["writing"] - (stage in ("state", "buffer", "best"))
    assert record["generation"] == committed
    resumed = LeaderTrainer(run, resume=True, progress=False)
    assert resumed.frames == record["frames"] == len(resumed.buffer)  # the buffer never runs ahead of the state
    assert len(resumed.evals) == committed
    with open(run / "best.pt", "rb") as a, open(run / record["files"]["best"], "rb") as b:
        assert a.read() == b.read()                                      # best.pt is never newer than the state
    out = resumed.run()
    assert out["frames"] == 256 and out["stopped_by"] == "max_frames"
    assert sorted(p.name for p in (run / "ckpt").iterdir()) == sorted(
        {f.split("/")[1] for f in committed_checkpoint(run)["files"].values()})  # superseded generations removed


def test_real_sigkill_during_a_checkpoint_then_resume(tmp_path):
    run = tmp_path / "run"
    script = textwrap.dedent(f"""
        import os, signal
        from hhypidrl.config import LeaderSACConfig
        from hhypidrl.training.leader import LeaderTrainer
        cfg = LeaderSACConfig.from_dict({TINY.to_dict()!r})
        def at(self, stage):
            if stage == "buffer" and self.generation == 1:
                os.kill(os.getpid(), signal.SIGKILL)
        LeaderTrainer._at = at
        LeaderTrainer({str(run)!r}, cfg, progress=False).run()
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL
    assert committed_checkpoint(run)["generation"] == 1
    resumed = LeaderTrainer(run, resume=True, progress=False)        # the dead process's lock is gone
    assert resumed.frames == len(resumed.buffer) == committed_checkpoint(run)["frames"]
    assert resumed.run()["frames"] == 256


def test_missing_or_corrupt_checkpoint_files_are_named(tmp_path):
    run = tmp_path / "run"
    LeaderTrainer(run, TINY.replace(max_frames=96), progress=False).run()
    with pytest.raises(CheckpointError, match="the run finished with keep_buffer=false"):
        trainer = LeaderTrainer(run, resume=True, progress=False)
        trainer.extend_budget(max_frames=128)
        trainer.run()
    record = committed_checkpoint(run)
    state = run / record["files"]["state"]
    data = bytearray(state.read_bytes())
    data[len(data) // 2] ^= 0x40
    state.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=rf"{state.name}: corrupt"):
        LeaderTrainer(run, resume=True, progress=False)
    state.unlink()
    with pytest.raises(CheckpointError, match=rf"{state.name}: missing"):
        LeaderTrainer(run, resume=True, progress=False)
    with pytest.raises(CheckpointError, match="not a run folder"):
        LeaderTrainer(tmp_path / "empty", resume=True, progress=False)


def test_a_finished_run_resumes_without_training(tmp_path):
    run = tmp_path / "run"
    LeaderTrainer(run, TINY.replace(max_frames=96, keep_buffer=True), progress=False).run()
    again = LeaderTrainer(run, resume=True, progress=False)
    out = again.run()
    assert out["frames"] == 96 and out["stopped_by"] == "max_frames"
    more = LeaderTrainer(run, resume=True, progress=False)
    more.extend_budget(max_frames=160)
    assert more.run()["frames"] == 160


def test_second_trainer_on_a_run_folder_is_refused(tmp_path):
    run = tmp_path / "run"
    first = LeaderTrainer(run, TINY, progress=False)
    config = (run / "config.json").read_text()
    with pytest.raises(RunFolderBusy, match=f"{run} is in use by another trainer \\(pid {os.getpid()}\\)"):
        LeaderTrainer(run, TINY.replace(hidden=32), progress=False)
    assert (run / "config.json").read_text() == config               # the first run's config is untouched
    first.lock.release()
    LeaderTrainer(run, TINY, progress=False).lock.release()           # free again once released


def test_non_finite_loss_stops_at_the_last_good_checkpoint(tmp_path, monkeypatch):
    run = tmp_path / "run"
    calls = {"n": 0}
    real = LeaderTrainer.update_step

    def update(self):
        calls["n"] += 1
        out = real(self)
        return {**out, "loss_qvalue": torch.tensor(math.nan)} if calls["n"] > 4 else out

    monkeypatch.setattr(LeaderTrainer, "update_step", update)
    with pytest.raises(TrainingDiverged, match=r"non-finite loss_qvalue at update 5 .* \(generation 2\)"):
        LeaderTrainer(run, TINY, progress=False).run()                # evaluations at frames 32 and 96; NaN at 160
    assert committed_checkpoint(run)["generation"] == 2


def test_non_finite_weights_are_never_checkpointed(tmp_path, monkeypatch):
    run = tmp_path / "run"
    real = LeaderTrainer.evaluate_policy

    def poison_then_evaluate(self):
        if self.generation == 1:
            with torch.no_grad():
                next(self.agent.actor.parameters()).fill_(math.inf)
        return real(self)

    monkeypatch.setattr(LeaderTrainer, "evaluate_policy", poison_then_evaluate)
    with pytest.raises(TrainingDiverged, match="non-finite weights"):
        LeaderTrainer(run, TINY, progress=False).run()
    assert committed_checkpoint(run)["generation"] == 1


def test_checkpoint_kind_and_integrity(tmp_path):
    path = tmp_path / "p.pt"
    save_checkpoint({"actor": {"w": torch.ones(3)}, "hidden": 4, "env_config": {}}, path, "leader")
    assert torch.equal(load_checkpoint(path, "leader")["actor"]["w"], torch.ones(3))
    with pytest.raises(CheckpointError, match=r"p.pt: is a leader policy checkpoint, expected a follower policy"):
        load_checkpoint(path, "followers")
    data = bytearray(path.read_bytes())
    i = data.find(b"\x00\x00\x80\x3f")                                    # a float32 1.0 of the payload
    for k in range(64):
        data[i + k] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="p.pt: corrupt checkpoint"):  # the hash is checked before reading
        load_checkpoint(path, "leader")
    for content in (b"", os.urandom(256)):
        path.write_bytes(content)
        with pytest.raises(CheckpointError, match="p.pt: not a readable checkpoint, expected a leader policy"):
            load_checkpoint(path, "leader")
    legacy = tmp_path / "old.pt"
    torch.save({"actors": [], "hidden": 4, "obs_dim": 2}, legacy)
    # files from before the format are not opened: the error names their format and the command converting them
    with pytest.raises(CheckpointError, match=r"old.pt: is a follower policy checkpoint in the old hhypidrl format 0 "
                                              r".*upgrade .*old.pt$"):
        load_checkpoint(legacy, "followers")
    with pytest.raises(CheckpointError, match=r"old.pt: is a follower policy .*\(expected a leader policy\)"):
        load_checkpoint(legacy, "leader")
    upgrade_file(legacy)
    assert load_checkpoint(legacy, "followers")["hidden"] == 4


@pytest.mark.parametrize("capacity, frames", [(1000, 150), (100, 250)], ids=["partial", "wrapped"])
def test_buffer_state_keeps_only_the_filled_part_and_samples_the_same(capacity, frames):
    torch.manual_seed(0)
    rb = make_per_buffer(capacity, 8)
    for _ in range(frames // 50):
        rb.extend(TensorDict(a=torch.randn(50, 2), batch_size=[50]))
        batch = rb.sample()
        batch.set("td_error", torch.rand(8))
        rb.update_tensordict_priority(batch)
    state = buffer_state(rb)
    assert state["data"].batch_size[0] == min(capacity, frames)
    copy = make_per_buffer(capacity, 8)
    restore_buffer(copy, state)
    np.random.seed(1)
    a = rb.sample()
    np.random.seed(1)
    b = copy.sample()
    assert torch.equal(a["index"], b["index"]) and torch.equal(a["a"], b["a"])
    torch.testing.assert_close(a["priority_weight"], b["priority_weight"])
    rb.extend(TensorDict(a=torch.ones(5, 2), batch_size=[5]))
    copy.extend(TensorDict(a=torch.ones(5, 2), batch_size=[5]))
    assert torch.equal(rb.storage[: len(rb)]["a"], copy.storage[: len(copy)]["a"])   # same cursor after restore
    with pytest.raises(ValueError, match="capacity"):
        restore_buffer(make_per_buffer(capacity + 1, 8), state)


def test_training_cpu_time_is_logged_kept_and_carried_over_a_resume(tmp_path, monkeypatch):
    """``eval/cpu_s`` (process CPU seconds of training) grows with every evaluation, is saved in the checkpoint and
    continues from it on resume (as ``eval/wall_s`` does)."""
    from hhypidrl.runs import read_scalar
    run = tmp_path / "run"
    monkeypatch.setattr(LeaderTrainer, "_at", _kill_at("commit", {}))
    with pytest.raises(Killed):
        LeaderTrainer(run, TINY, seed=0, progress=False).run()
    monkeypatch.undo()
    resumed = LeaderTrainer(run, resume=True, progress=False)
    kept = resumed.cpu
    assert kept > 0.0
    out = resumed.run()
    _, cpu = read_scalar(run, "eval/cpu_s")
    assert len(cpu) == len(resumed.evals) and all(b >= a for a, b in zip(cpu, cpu[1:]))
    assert kept <= cpu[-1] <= out["cpu_s"]
