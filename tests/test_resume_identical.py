"""A run killed (SIGKILL, in a child process) and resumed ends bit-identical to the uninterrupted run on the same
machine: learner and optimiser state, replay buffers, ``best.pt``, the evaluation history and the episode logs
(wall and CPU times apart). Kills land between checkpoints (mid-update) and inside a checkpoint's writes."""
import json
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch
from tensordict import TensorDictBase

from hhypidrl.checkpoints import load_checkpoint
from hhypidrl.training.base import committed_checkpoint

LEADER = {"num_envs": 4, "frames_per_batch": 32, "updates_per_batch": 2, "init_random_frames": 32, "max_frames": 256,
          "max_minutes": 0.0, "batch_size": 16, "buffer_size": 1000, "eval_every_frames": 64, "eval_episodes": 2,
          "hidden": 16, "stop_after_evals": 0, "threads": 1}
FOLLOWERS = {"num_envs": 4, "frames_per_batch": 32, "updates_per_batch": 2, "max_frames": 256, "max_minutes": 0.0,
             "batch_size": 16, "buffer_size": 4096, "eval_every_frames": 64, "eval_episodes": 4, "hidden": 16,
             "critic_warmup_updates": 2, "threads": 1}

GENERAL = {"num_envs": 2, "n_max": 3, "frames_per_batch": 40, "updates_per_batch": 2, "max_frames": 240,
           "max_minutes": 0.0, "batch_size": 16, "buffer_size": 2000, "eval_every_frames": 80, "eval_episodes": 2,
           "validation_random": 1, "pool_size": 3, "hidden": 16, "critic_warmup_updates": 2, "threads": 1}

CHILD = textwrap.dedent("""
    import os, signal, sys, json
    kind, run, cfg, kill, resume = sys.argv[1], sys.argv[2], json.loads(sys.argv[3]), sys.argv[4], sys.argv[5] == "1"
    if kind == "leader":
        from hhypidrl.config import LeaderSACConfig as Cfg
        from hhypidrl.training.leader import LeaderTrainer as Trainer
        extra = {}
    elif kind == "general":
        from hhypidrl.config.follower_sac import GeneralFollowerSACConfig as Cfg
        from hhypidrl.agents.leader import formation_aware_leader_for
        from hhypidrl.config import ControlConfig, FormationConfig, FormationEnvConfig
        from hhypidrl.training.general import GeneralFollowerTrainer as Trainer
        _, limit, _ = formation_aware_leader_for(FormationConfig(name="triangle"))
        extra = {} if resume else {"env_cfg": FormationEnvConfig(feasibility=limit,
                                                                 control=ControlConfig(ff_source="intent"))}
    else:
        from hhypidrl.agents.scripted import PursuitLeader
        from hhypidrl.config.follower_sac import FollowerSACConfig as Cfg
        from hhypidrl.training.followers import FollowerTrainer as Trainer
        extra = {"leader_policy": PursuitLeader()}
    if kill.startswith("update:"):            # mid-batch, between two checkpoints
        at_update, real = int(kill[7:]), Trainer.update_step
        def update_step(self):
            if self.updates == at_update:
                os.kill(os.getpid(), signal.SIGKILL)
            return real(self)
        Trainer.update_step = update_step
    elif kill.startswith("stage:"):           # inside the writes of a checkpoint generation
        stage, gen = kill[6:].split("@")
        def at(self, name):
            writing = self.generation + (name in ("state", "buffer", "best", "commit"))
            if name == stage and writing == int(gen):
                os.kill(os.getpid(), signal.SIGKILL)
        Trainer._at = at
    if resume:
        Trainer(run, resume=True, progress=False, **extra).run()
    else:
        Trainer(run, Cfg.from_dict(cfg), seed=3, progress=False, **extra).run()
""")


def _child(kind, run, cfg, kill="none", resume=False):
    return subprocess.run([sys.executable, "-c", CHILD, kind, str(run), json.dumps(cfg), kill, "1" if resume else "0"],
                          capture_output=True, text=True, timeout=300)


def _assert_same(a, b, where="state"):
    """Exact equality of nested checkpoint contents, wall and CPU times skipped."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), where
        for k in a:
            if k not in ("wall", "cpu") and not str(k).endswith(("wall_s", "cpu_s")):
                _assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b), where
    elif isinstance(a, TensorDictBase):
        assert isinstance(b, TensorDictBase) and a.batch_size == b.batch_size, where
        assert set(a.keys(True, True)) == set(b.keys(True, True)), where
        for k in a.keys(True, True):
            _assert_same(a.get(k), b.get(k), f"{where}.{k}")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and np.array_equal(a, b), where
    else:
        assert a == b or (a != a and b != b), f"{where}: {a!r} != {b!r}"


def _final(run, best_kind):
    record = committed_checkpoint(run)
    state = load_checkpoint(run / record["files"]["state"], "trainer")
    buffers = load_checkpoint(run / record["files"]["buffer"], "buffer")
    episodes = {p.name: p.read_text() for p in sorted((run / "logs" / "scalars" / "episode").glob("*.csv"))}
    return state, buffers, load_checkpoint(run / "best.pt", best_kind), episodes


@pytest.mark.parametrize("kind, cfg, kills", [
    ("leader", LEADER, ["update:9", "stage:state@3"]),
    ("followers", FOLLOWERS, ["update:5", "stage:published@2"]),
    ("general", GENERAL, ["update:5", "stage:published@2"]),
])
def test_killed_and_resumed_equals_uninterrupted(tmp_path, kind, cfg, kills):
    cfg = {**cfg, "keep_buffer": True}
    best_kind = "leader" if kind == "leader" else "followers"
    ref = tmp_path / "ref"
    proc = _child(kind, ref, cfg)
    assert proc.returncode == 0, proc.stderr[-2000:]
    want = _final(ref, best_kind)
    for kill in kills:
        run = tmp_path / kill.replace(":", "_").replace("@", "_")
        proc = _child(kind, run, cfg, kill)
        assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
        assert committed_checkpoint(run)["frames"] < cfg["max_frames"]
        proc = _child(kind, run, cfg, resume=True)
        assert proc.returncode == 0, proc.stderr[-2000:]
        got = _final(run, best_kind)
        for name, a, b in zip(("trainer state", "replay buffers", "best.pt", "episode logs"), want, got):
            _assert_same(a, b, f"{kill}: {name}")
