"""A checkpoint never runs code: every loader is given files whose pickle would call ``os.system`` (in the old formats,
as a bare pickle, and inside the format-2 container with a wrong and with a right SHA-256), and nothing runs; the error
is one line naming the file. Plus round trips, damaged, truncated, foreign and old-format files, and the upgrade."""
import base64
import hashlib
import io
import json
import os
import pickle
import shlex
import shutil
import struct
import subprocess
import sys
import zipfile
from collections import OrderedDict
from pathlib import Path

import numpy as np
import pytest
import torch
from _recipes import load_recipe
from tensordict import TensorDict

from hhypidrl import cli
from hhypidrl.agents.followers import load_follower_policy, shipped_followers_path
from hhypidrl.agents.leader import SHIPPED_LEADER, load_leader_policy
from hhypidrl.agents.per import make_per_buffer
from hhypidrl.checkpoints import (MAGIC, CheckpointError, describe, load_checkpoint, main as checkpoints_main,
                                  save_checkpoint, upgrade_file, upgrade_run_folder)
from hhypidrl.config import LeaderSACConfig
from hhypidrl.replay_state import buffer_state, restore_buffer
from hhypidrl.sweeps import read_result
from hhypidrl.training.base import committed_checkpoint, trainer_state
from hhypidrl.training.leader import LeaderTrainer

TINY = LeaderSACConfig(num_envs=4, frames_per_batch=32, updates_per_batch=1, init_random_frames=32, max_frames=96,
                       max_minutes=0.0, batch_size=16, buffer_size=1000, eval_every_frames=64, eval_episodes=2,
                       hidden=16, stop_after_evals=0, keep_buffer=True)
ASSETS = Path(SHIPPED_LEADER).parent


# ------------------------------------------------------------------------------------------ hostile files
class Evil:
    """Unpickling this runs ``touch SENTINEL`` (what a tampered checkpoint would do with a worse command)."""

    def __init__(self, sentinel):
        self.sentinel = str(sentinel)

    def __reduce__(self):
        return os.system, (f"touch {shlex.quote(self.sentinel)}",)


def _torch_bytes(obj) -> bytes:
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def _evil_layout(kind: str, sentinel) -> dict:
    """A dict with the keys of ``kind`` (so old-format sniffing sees that kind) and the payload that runs code."""
    keys = {"leader": ("actor", "hidden", "env_config"), "followers": ("actors", "hidden", "obs_dim"),
            "trainer": ("learner", "frames"), "buffer": ("len", "capacity", "writer")}[kind]
    return {k: (Evil(sentinel) if i == 0 else 1) for i, k in enumerate(keys)}


def container(payload: bytes, kind: str, *, sha256: str | None = None, version: int = 2) -> bytes:
    """The format-2 container, built here independently of the code under test."""
    header = json.dumps({"kind": kind, "payload_bytes": len(payload),
                         "sha256": sha256 or hashlib.sha256(payload).hexdigest()}).encode()
    return struct.pack("<8sII", b"HHYPIDRL", version, len(header)) + header + payload


def old_format1(obj, kind: str) -> bytes:
    """What ``save_checkpoint`` wrote before format 2 (a torch pickle holding the payload and its hash)."""
    payload = _torch_bytes(obj)
    return _torch_bytes({"format": "hhypidrl", "kind": kind, "sha256": hashlib.sha256(payload).hexdigest(),
                         "payload": payload})


VARIANTS = ("format0", "format1", "pickle", "wrong_hash", "right_hash")


def hostile(variant: str, kind: str, sentinel) -> bytes:
    evil = _evil_layout(kind, sentinel)
    if variant == "format0":
        return _torch_bytes(evil)
    if variant == "format1":
        return old_format1(evil, kind)
    if variant == "pickle":
        return pickle.dumps(evil)
    if variant == "wrong_hash":
        return container(_torch_bytes(evil), kind, sha256="0" * 64)
    return container(_torch_bytes(evil), kind)


def _one_line_naming(text: str, path) -> None:
    """One line that names ``path`` (or one of the paths given)."""
    paths = path if isinstance(path, tuple) else (path,)
    assert "\n" not in text.strip() and any(p.name in text for p in paths), text


# ------------------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def leader_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("leader") / "run"
    LeaderTrainer(run, TINY, seed=0, progress=False).run()
    return run


@pytest.fixture(scope="module")
def ablation_run(tmp_path_factory):
    """A follower run folder trained by recipes/ablation.py's ``_train`` (wall-capped, so it keeps its buffer and
    resumes), with its ``trained.json`` removed: calling ``_train`` again resumes it from its checkpoint."""
    pytest.importorskip("ray")
    abl = load_recipe("ablation")
    params = {"formation": "triangle", "condition": "nominal", "case": "ff+pd+rl", "seed": 0,
              "train": {"max_minutes": 0.01, "threads": 1, "num_envs": 4, "frames_per_batch": 8, "batch_size": 8,
                        "hidden": 16, "eval_episodes": 2}}
    train_dir = tmp_path_factory.mktemp("ablation") / "run" / "train"
    abl._train(abl.env_config(params), params, train_dir, load_leader_policy())
    (train_dir / "trained.json").unlink()
    assert committed_checkpoint(train_dir)["stopped_by"] == "max_minutes"
    return train_dir, params


def _replace_in_run(run: Path, name: str, data: bytes) -> Path:
    """Put ``data`` in the run's ``name`` file and record its real SHA-256 in checkpoint.json (a tamperer can)."""
    record = json.loads((run / "checkpoint.json").read_text())
    path = run / record["files"][name]
    path.write_bytes(data)
    record["sha256"][name] = hashlib.sha256(data).hexdigest()
    (run / "checkpoint.json").write_text(json.dumps(record))
    return path


# ------------------------------------------------------------------------------------------ every loader
def _hostile_file(tmp_path, variant, kind, sentinel):
    path = tmp_path / "x.pt"
    path.write_bytes(hostile(variant, kind, sentinel))
    return path


def _leader(tmp_path, leader_run, ablation_run, variant, sentinel):
    path = _hostile_file(tmp_path, variant, "leader", sentinel)
    return path, lambda: load_leader_policy(path)


def _followers(tmp_path, leader_run, ablation_run, variant, sentinel):
    path = _hostile_file(tmp_path, variant, "followers", sentinel)
    return path, lambda: load_follower_policy(path)


def _trainer_state(tmp_path, leader_run, ablation_run, variant, sentinel):
    run = tmp_path / "run"
    shutil.copytree(leader_run, run)
    path = _replace_in_run(run, "state", hostile(variant, "trainer", sentinel))
    return path, lambda: trainer_state(run)


def _trainer_resume(tmp_path, leader_run, ablation_run, variant, sentinel):
    run = tmp_path / "run"
    shutil.copytree(leader_run, run)
    path = _replace_in_run(run, "state", hostile(variant, "trainer", sentinel))
    return path, lambda: LeaderTrainer(run, resume=True, progress=False)


def _buffer(tmp_path, leader_run, ablation_run, variant, sentinel):
    run = tmp_path / "run"
    shutil.copytree(leader_run, run)
    path = _replace_in_run(run, "buffer", hostile(variant, "buffer", sentinel))
    return path, lambda: LeaderTrainer(run, resume=True, progress=False)


def _best_in_run(tmp_path, leader_run, ablation_run, variant, sentinel):
    run = tmp_path / "run"
    shutil.copytree(leader_run, run)
    path = _replace_in_run(run, "best", hostile(variant, "leader", sentinel))

    def call():                 # resuming checks the kept policy's container, publishes it; loading it refuses it
        LeaderTrainer(run, resume=True, progress=False).lock.release()
        load_leader_policy(run / "best.pt")
    return (path, run / "best.pt"), call


def _ablation_best(tmp_path, leader_run, ablation_run, variant, sentinel):
    abl = load_recipe("ablation")
    train = tmp_path / "study" / "triangle_nominal_ff+pd+rl_s0" / "train"
    train.mkdir(parents=True)
    (train / "trained.json").write_text("{}")
    path = train / "best.pt"
    path.write_bytes(hostile(variant, "followers", sentinel))
    return path, lambda: abl._train(None, {}, train, None)


def _ablation_resume(tmp_path, leader_run, ablation_run, variant, sentinel):
    abl = load_recipe("ablation")
    src, params = ablation_run
    train = tmp_path / "train"
    shutil.copytree(src, train)
    path = _replace_in_run(train, "state", hostile(variant, "trainer", sentinel))
    return path, lambda: abl._train(abl.env_config(params), params, train, load_leader_policy())


def _recipe_call(name, argv):
    mod = load_recipe(name)

    def call():
        cli.run(mod.main, argv)
    return call


def _evaluate_leader_recipe(tmp_path, leader_run, ablation_run, variant, sentinel):
    path = _hostile_file(tmp_path, variant, "leader", sentinel)
    return path, _recipe_call("evaluate_leader", ["--checkpoint", str(path), "--episodes", "2"])


def _evaluate_followers_recipe(tmp_path, leader_run, ablation_run, variant, sentinel):
    path = _hostile_file(tmp_path, variant, "followers", sentinel)
    return path, _recipe_call("evaluate_followers", ["--controller", "hm-drl", "--followers", str(path),
                                                     "--episodes", "2"])


def _upgrade(tmp_path, leader_run, ablation_run, variant, sentinel):
    path = _hostile_file(tmp_path, variant, "leader", sentinel)
    return path, lambda: upgrade_file(path)


def _info(tmp_path, leader_run, ablation_run, variant, sentinel):
    path = _hostile_file(tmp_path, variant, "followers", sentinel)

    def call():
        text = describe(path)
        if variant in ("format0", "format1", "pickle"):
            raise CheckpointError(text)        # describe() reports old/foreign files instead of raising
    return path, call


LOADERS = {"leader": _leader, "followers": _followers, "trainer_state": _trainer_state,
           "trainer_resume": _trainer_resume, "buffer": _buffer, "best_in_run": _best_in_run,
           "ablation_best": _ablation_best, "ablation_resume": _ablation_resume,
           "evaluate_leader_recipe": _evaluate_leader_recipe, "evaluate_followers_recipe": _evaluate_followers_recipe,
           "upgrade": _upgrade, "info": _info}


@pytest.fixture
def lazy_ablation_run(request):
    return request.getfixturevalue("ablation_run") if "ablation" in request.node.callspec.params["loader"] else None


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("loader", list(LOADERS))
def test_a_hostile_checkpoint_runs_nothing_in_any_loader(tmp_path, leader_run, lazy_ablation_run, capsys, loader,
                                                         variant):
    if loader == "ablation_resume":
        pytest.importorskip("ray")
    sentinel = tmp_path / "SENTINEL"
    path, call = LOADERS[loader](tmp_path, leader_run, lazy_ablation_run, variant, sentinel)
    if loader.endswith("_recipe"):
        with pytest.raises(SystemExit) as exit_info:
            call()
        assert exit_info.value.code == 2
        err = capsys.readouterr().err
        assert "Traceback" not in err
        lines = [line for line in err.splitlines() if line.startswith("error:")]
        assert len(lines) == 1
        message = lines[0]
    else:
        with pytest.raises(CheckpointError) as err_info:
            call()
        message = str(err_info.value)
    assert not sentinel.exists(), f"{loader} ran the pickle of a {variant} file"
    _one_line_naming(message, path)
    if variant == "wrong_hash":
        assert "corrupt" in message or "SHA-256" in message
    if variant == "right_hash":
        assert "refused" in message and "posix.system" in message


def test_the_hostile_files_do_run_code_when_unpickled_the_old_way(tmp_path):
    """The control: what the loaders refuse is real (the old ``weights_only=False`` load runs the command)."""
    sentinel = tmp_path / "SENTINEL"
    path = tmp_path / "x.pt"
    path.write_bytes(hostile("format0", "leader", sentinel))
    torch.load(path, weights_only=False)
    assert sentinel.exists()


def test_the_upgrade_command_refuses_a_hostile_file_in_one_line(tmp_path):
    sentinel = tmp_path / "SENTINEL"
    path = tmp_path / "x.pt"
    path.write_bytes(hostile("format1", "followers", sentinel))
    before = path.read_bytes()
    assert checkpoints_main(["upgrade", str(path)]) == 2
    assert not sentinel.exists() and path.read_bytes() == before        # refused and left as it was


# ------------------------------------------------------------------------------------------ SB3 files
def _sb3_model(seed=0):
    gym = pytest.importorskip("gymnasium")
    sb3 = pytest.importorskip("stable_baselines3")
    from hhypidrl.gym import LEADER_NAV_ID
    return sb3.SAC("MlpPolicy", gym.make(LEADER_NAV_ID), policy_kwargs={"net_arch": [16, 16]}, seed=seed,
                   device="cpu")


def _evil_sb3_zip(good: Path, out: Path, sentinel, *, data=True, policy=True) -> None:
    """``good`` with its ``data`` entry (SB3 cloudpickles objects there) and/or its ``policy.pth`` made hostile."""
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(out, "w") as dst:
        for item in src.infolist():
            content = src.read(item.filename)
            if item.filename == "data" and data:
                fields = json.loads(content)
                fields["observation_space"] = {":type:": "<class 'x'>", ":serialized:": base64.b64encode(
                    pickle.dumps(Evil(sentinel))).decode()}
                content = json.dumps(fields).encode()
            if item.filename == "policy.pth" and policy:
                content = _torch_bytes(OrderedDict(w=Evil(sentinel)))
            dst.writestr(item, content)


def test_sb3_parameters_round_trip_without_reading_data(tmp_path):
    from hhypidrl.checkpoints import sha256_file
    from hhypidrl.gym.sb3 import load_sb3_parameters
    model, other = _sb3_model(0), _sb3_model(1)
    path = tmp_path / "best_model.zip"
    model.save(path)
    sentinel = tmp_path / "SENTINEL"
    hostile_data = tmp_path / "data_only.zip"
    _evil_sb3_zip(path, hostile_data, sentinel, policy=False)
    load_sb3_parameters(other, hostile_data)                     # the weights load; 'data' is never read
    assert not sentinel.exists()
    mine, theirs = model.policy.state_dict(), other.policy.state_dict()
    assert mine.keys() == theirs.keys() and all(torch.equal(mine[k], theirs[k]) for k in mine)
    load_sb3_parameters(other, path, sha256=sha256_file(path))
    with pytest.raises(CheckpointError, match="best_model.zip: corrupt or replaced"):
        load_sb3_parameters(other, path, sha256="0" * 64)


@pytest.mark.parametrize("case", ["policy", "both", "not_a_zip", "directory", "missing"])
def test_a_hostile_sb3_file_runs_nothing(tmp_path, case):
    from hhypidrl.gym.sb3 import load_sb3_parameters
    model = _sb3_model()
    good = tmp_path / "good.zip"
    model.save(good)
    sentinel = tmp_path / "SENTINEL"
    path = tmp_path / "best_model.zip"
    if case in ("policy", "both"):
        _evil_sb3_zip(good, path, sentinel, data=case == "both")
    elif case == "not_a_zip":
        path.write_bytes(pickle.dumps(Evil(sentinel)))
    elif case == "directory":
        path.mkdir()
    with pytest.raises(CheckpointError) as err:
        load_sb3_parameters(model, path)
    assert not sentinel.exists()
    _one_line_naming(str(err.value), path)


def test_sb3_own_loader_would_run_the_hostile_data(tmp_path):
    """The control for the SB3 path: SB3's ``SAC.load`` unpickles ``data`` (why the recipe does not call it)."""
    sb3 = pytest.importorskip("stable_baselines3")
    model = _sb3_model()
    good, path, sentinel = tmp_path / "good.zip", tmp_path / "evil.zip", tmp_path / "SENTINEL"
    model.save(good)
    _evil_sb3_zip(good, path, sentinel, policy=False)
    try:
        sb3.SAC.load(path, device="cpu")
    except Exception:  # noqa: BLE001 - what matters is that the command ran first
        pass
    assert sentinel.exists()


# ------------------------------------------------------------------------------------------ round trips
def test_round_trip_of_plain_data_numpy_and_tensordicts(tmp_path):
    sd = OrderedDict(w=torch.randn(3, 2), b=torch.zeros(2, dtype=torch.float64))
    sd._metadata = OrderedDict({"": {"version": 1}})
    td = TensorDict({"obs": torch.randn(4, 3), "next": TensorDict({"r": torch.ones(4, 3, 1), "d": torch.zeros(
        4, 3, dtype=torch.bool)}, batch_size=[4, 3])}, batch_size=[4])
    obj = {"sd": sd, "rng": np.random.get_state(), "arr": np.arange(6, dtype=np.float32).reshape(2, 3),
           "scalar": np.float64(2.5), "big": 2 ** 127 + 1, "bytes": b"\x00\xff", "none": None, "tuple": (1, "a", 2.0),
           "td": td, "list": [np.int64(3), {"x": np.zeros(0, dtype=np.uint8)}], "gen": torch.Generator().get_state()}
    path = tmp_path / "t.pt"
    save_checkpoint(obj, path, "buffer")
    back = load_checkpoint(path, "buffer")
    assert type(back["sd"]) is OrderedDict and back["sd"]._metadata == sd._metadata
    assert all(torch.equal(back["sd"][k], sd[k]) for k in sd)
    state = back["rng"]
    assert isinstance(state, tuple) and state[1].dtype == np.uint32 and np.array_equal(state[1], obj["rng"][1])
    np.random.set_state(state)
    assert back["arr"].dtype == np.float32 and np.array_equal(back["arr"], obj["arr"])
    assert back["scalar"] == 2.5 and type(back["scalar"]) is float and back["big"] == 2 ** 127 + 1
    assert back["bytes"] == b"\x00\xff" and back["none"] is None and back["tuple"] == (1, "a", 2.0)
    assert isinstance(back["td"], TensorDict) and back["td"].batch_size == torch.Size([4])
    assert back["td"]["next"].batch_size == torch.Size([4, 3]) and (back["td"] == td).all()
    assert back["list"][0] == 3 and back["list"][1]["x"].dtype == np.uint8
    assert torch.equal(back["gen"], obj["gen"])


@pytest.mark.parametrize("bad, needle", [({"f": os.getcwd}, "getcwd"), ({"o": object()}, "object"),
                                         ({"a": np.array([object()])}, "dtype object"),
                                         ({"__hhypidrl__": 1}, "reserved")])
def test_what_the_safe_loader_would_refuse_is_never_written(tmp_path, bad, needle):
    path = tmp_path / "t.pt"
    with pytest.raises(TypeError, match=needle):
        save_checkpoint(bad, path, "buffer")
    assert not path.exists()


def test_buffer_state_round_trips_through_its_file(tmp_path):
    torch.manual_seed(0)
    rb = make_per_buffer(100, 8)
    for _ in range(3):
        rb.extend(TensorDict(a=torch.randn(50, 2), nxt=TensorDict(r=torch.randn(50, 1), batch_size=[50]),
                             batch_size=[50]))
        batch = rb.sample()
        batch.set("td_error", torch.rand(8))
        rb.update_tensordict_priority(batch)
    save_checkpoint({"b": buffer_state(rb)}, tmp_path / "buffer.pt", "buffer")
    copy = make_per_buffer(100, 8)
    restore_buffer(copy, load_checkpoint(tmp_path / "buffer.pt", "buffer")["b"])
    np.random.seed(1)
    a = rb.sample()
    np.random.seed(1)
    b = copy.sample()
    assert torch.equal(a["index"], b["index"]) and torch.equal(a["nxt", "r"], b["nxt", "r"])


def test_shipped_assets_are_format_2_and_verified():
    files = sorted(ASSETS.glob("*.pt"))
    assert len(files) >= 8
    for path in files:
        assert path.read_bytes()[:8] == MAGIC
        assert "format 2" in describe(path) and "(verified)" in describe(path)
        kind = "leader" if path.name.startswith("leader") else "followers"
        load_checkpoint(path, kind)
    assert load_leader_policy() is not None and load_follower_policy(shipped_followers_path()) is not None


# ------------------------------------------------------------------------------------------ damaged files
@pytest.fixture
def policy_file(tmp_path):
    path = tmp_path / "p.pt"
    save_checkpoint({"actor": {"w": torch.arange(64.0)}, "hidden": 4, "env_config": {}}, path, "leader")
    return path


def _header_end(data: bytes) -> int:
    return 16 + struct.unpack_from("<I", data, 12)[0]


@pytest.mark.parametrize("where, needle", [
    ("magic", "not a readable checkpoint, expected a leader policy"),
    ("version", "checkpoint format"),
    ("header_length", "header"),
    ("header", "header"),
    ("payload_first", "corrupt checkpoint"),
    ("payload_last", "corrupt checkpoint"),
])
def test_a_flipped_byte_anywhere_is_one_line_naming_the_file(policy_file, where, needle):
    data = bytearray(policy_file.read_bytes())
    i = {"magic": 0, "version": 8, "header_length": 14, "header": 20, "payload_first": _header_end(data),
         "payload_last": len(data) - 1}[where]
    data[i] ^= 0x10 if where != "header" else 0x01
    policy_file.write_bytes(bytes(data))
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(policy_file, "leader")
    assert needle in str(err.value) or where == "header"
    _one_line_naming(str(err.value), policy_file)


@pytest.mark.parametrize("keep", ["empty", "magic", "prefix", "in_header", "no_payload", "half", "minus_one"])
def test_a_truncated_file_is_one_line_naming_the_file(policy_file, keep):
    data = policy_file.read_bytes()
    n = {"empty": 0, "magic": 8, "prefix": 16, "in_header": _header_end(data) - 3, "no_payload": _header_end(data),
         "half": len(data) // 2, "minus_one": len(data) - 1}[keep]
    policy_file.write_bytes(data[:n])
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(policy_file, "leader")
    _one_line_naming(str(err.value), policy_file)
    if keep in ("no_payload", "half", "minus_one"):
        assert "truncated" in str(err.value)


def test_trailing_bytes_wrong_kind_and_versions(policy_file, tmp_path):
    data = policy_file.read_bytes()
    policy_file.write_bytes(data + b"\x00")
    with pytest.raises(CheckpointError, match=r"p.pt: longer than its header says"):
        load_checkpoint(policy_file, "leader")
    policy_file.write_bytes(data)
    with pytest.raises(CheckpointError, match=r"p.pt: is a leader policy checkpoint, expected a follower policy$"):
        load_checkpoint(policy_file, "followers")
    with pytest.raises(CheckpointError, match=r"p.pt: is a leader policy checkpoint, expected a trainer state$"):
        load_checkpoint(policy_file, "trainer")
    payload = data[_header_end(data):]
    for version, needle in ((3, "format 3, written by a newer hhypidrl"), (1, "format 1, written by an unknown")):
        policy_file.write_bytes(container(payload, "leader", version=version))
        with pytest.raises(CheckpointError, match=rf"p.pt: checkpoint {needle}"):
            load_checkpoint(policy_file, "leader")
    policy_file.write_bytes(container(payload, "square"))
    with pytest.raises(CheckpointError, match=r"p.pt: is 'square' checkpoint, expected a leader policy"):
        load_checkpoint(policy_file, "leader")
    policy_file.write_bytes(container(b"not a torch file", "leader"))          # right hash, foreign payload
    with pytest.raises(CheckpointError, match=r"p.pt: refused, its payload is not plain data"):
        load_checkpoint(policy_file, "leader")


def test_old_layouts_and_folders_are_one_line(tmp_path, leader_run):
    old = tmp_path / "actor_only.pt"
    save_checkpoint({"actor": {"w": torch.ones(2)}}, old, "leader")           # the layout before hidden/env_config
    with pytest.raises(CheckpointError, match=r"actor_only.pt: is a leader policy checkpoint without 'hidden', "
                                              r"'env_config' .*cannot be used$"):
        load_leader_policy(old)
    legacy = tmp_path / "legacy.pt"
    torch.save({"actor": {"w": torch.ones(2)}}, legacy)
    with pytest.raises(CheckpointError, match=r"legacy.pt: is a leader policy checkpoint in the old hhypidrl format 0 "
                                              r".*it was not opened.*upgrade .*legacy.pt$"):
        load_leader_policy(legacy)
    with pytest.raises(CheckpointError, match=r"legacy.pt: is a leader policy checkpoint without 'hidden'"):
        upgrade_file(legacy)                                                   # nothing to convert it into
    with pytest.raises(CheckpointError, match=rf"{leader_run}: is a run folder; pass its best.pt"):
        load_leader_policy(leader_run)
    empty_run = tmp_path / "fresh"
    empty_run.mkdir()
    (empty_run / "config.json").write_text("{}")
    with pytest.raises(CheckpointError, match="fresh: is a run folder without a best.pt yet"):
        load_follower_policy(empty_run)
    (empty_run / "best_model.zip").write_bytes(b"")
    with pytest.raises(CheckpointError, match="fresh: is a Stable-Baselines3 run folder"):
        load_leader_policy(empty_run)
    with pytest.raises(CheckpointError, match=rf"{tmp_path}: is a directory, not a leader policy checkpoint file"):
        load_leader_policy(tmp_path)
    with pytest.raises(CheckpointError, match="nothing.pt: no such checkpoint file"):
        load_leader_policy(tmp_path / "nothing.pt")


# ------------------------------------------------------------------------------------------ upgrade
def test_upgrade_keeps_every_tensor_and_the_command_runs(tmp_path):
    legacy = tmp_path / "leader_v1.pt"
    shipped = load_checkpoint(SHIPPED_LEADER, "leader")
    legacy.write_bytes(old_format1(shipped, "leader"))
    with pytest.raises(CheckpointError, match=r"leader_v1.pt: is a leader policy checkpoint in the old hhypidrl format 1"):
        load_leader_policy(legacy)
    proc = subprocess.run([sys.executable, "-m", "hhypidrl.checkpoints", "upgrade", str(legacy)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    assert proc.stdout.strip() == f"{legacy}: upgraded to format 2 (a leader policy)"
    back = load_checkpoint(legacy, "leader")
    assert back.keys() == shipped.keys() and back["env_config"] == shipped["env_config"]
    assert all(torch.equal(back["actor"][k], shipped["actor"][k]) for k in shipped["actor"])
    assert legacy.read_bytes() == SHIPPED_LEADER.read_bytes()                 # the same payload, the same bytes
    assert checkpoints_main(["upgrade", str(legacy)]) == 0                     # already format 2: nothing to do


def _to_old_format(run: Path) -> None:
    """Rewrite a run folder as the previous version wrote it (format-1 state and best, a raw buffer file)."""
    record = json.loads((run / "checkpoint.json").read_text())
    kinds = {"state": "trainer", "buffer": "buffer", "best": "leader"}
    for name, rel in record["files"].items():
        obj = load_checkpoint(run / rel, kinds[name])
        data = _torch_bytes(obj) if name == "buffer" else old_format1(obj, kinds[name])
        (run / rel).write_bytes(data)
        record["sha256"][name] = hashlib.sha256(data).hexdigest()
    shutil.copyfile(run / record["files"]["best"], run / "best.pt")
    (run / "checkpoint.json").write_text(json.dumps(record))


def test_an_old_run_folder_is_named_then_upgraded_and_resumes(tmp_path, leader_run):
    run = tmp_path / "run"
    shutil.copytree(leader_run, run)
    _to_old_format(run)
    with pytest.raises(CheckpointError, match=rf"{run}: written by an older hhypidrl .*upgrade {run}$"):
        LeaderTrainer(run, resume=True, progress=False)
    done = upgrade_run_folder(run)
    assert len(done) == 4 and all("upgraded to format 2" in line for line in done)
    resumed = LeaderTrainer(run, resume=True, progress=False)
    assert resumed.frames == len(resumed.buffer) == 96
    resumed.extend_budget(max_frames=128)
    assert resumed.run()["frames"] == 128


def test_a_broken_checkpoint_record_or_study_result_is_one_line(tmp_path, leader_run):
    run = tmp_path / "run"
    shutil.copytree(leader_run, run)
    record = json.loads((run / "checkpoint.json").read_text())
    record["files"]["state"] = "../../etc/passwd"
    (run / "checkpoint.json").write_text(json.dumps(record))
    with pytest.raises(CheckpointError, match="checkpoint.json: not a valid checkpoint record"):
        LeaderTrainer(run, resume=True, progress=False)
    (run / "checkpoint.json").write_text("[1, 2]")
    with pytest.raises(CheckpointError, match="checkpoint.json: not a valid checkpoint record"):
        LeaderTrainer(run, resume=True, progress=False)
    study_run = tmp_path / "study" / "a"
    study_run.mkdir(parents=True)
    (study_run / "result.json").write_text("{not json")
    with pytest.raises(CheckpointError, match=r"result.json: not a readable run result"):
        read_result(study_run)
