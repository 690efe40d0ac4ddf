"""Checkpoint files that say what they hold, prove they are whole, and never run code when opened.

Every policy, trainer-state and replay-buffer file hhypidrl writes is one container (format 2)::

    MAGIC (8 bytes, b"HHYPIDRL") | format version (uint32, little-endian) | header length N (uint32, little-endian)
    | header: N bytes of UTF-8 JSON {"kind", "payload_bytes", "sha256"} | payload: payload_bytes bytes

The payload is the ``torch.save`` of plain data: tensors, dicts, lists, tuples, strings, numbers, ``None``.
NumPy arrays and TensorDicts are stored as tagged dicts of tensors (:func:`to_plain`) and rebuilt on load
(:func:`from_plain`). :func:`load_checkpoint` checks, on the raw bytes and before anything is deserialised, the
magic, the format version, the header, the kind, the length and the SHA-256 of the payload; only then is the payload
read, with ``torch.load(..., weights_only=True)`` (no allow-list: nothing we save needs one), and its layout checked
for the kind. A pickle that would call code is refused by ``weights_only`` even with a right hash.

Files in the older formats (format 1: a ``torch.save``d dict with the payload and its hash inside, which needs
unpickling to check; format 0: a bare ``torch.save`` of the policy) are never opened by the loaders: the error names
the format and the command that converts them once, reading them with ``weights_only=True`` only::

    python -m hhypidrl.checkpoints upgrade FILE_OR_RUN_FOLDER...
    python -m hhypidrl.checkpoints info FILE...
"""
from __future__ import annotations

import argparse
import hashlib
import io
import json
import os
import pickletools
import re
import struct
import sys
import warnings
import zipfile
from collections import OrderedDict
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

MAGIC = b"HHYPIDRL"
VERSION = 2
_PREFIX = struct.Struct("<8sII")                  # magic, format version, header length
_MAX_HEADER = 1 << 16
FORMAT = "hhypidrl"                               # format 1's marker (read by ``upgrade`` only)
KINDS = ("leader", "followers", "trainer", "buffer")
KIND_NAMES = {"leader": "a leader policy", "followers": "a follower policy", "trainer": "a trainer state",
              "buffer": "a replay buffer state"}
# what a checkpoint of each kind must hold (the loaders index these keys)
REQUIRED = {"leader": ("actor", "hidden", "env_config"), "followers": ("actors", "hidden", "obs_dim"),
            "trainer": ("learner", "frames", "episodes", "updates", "wall", "best_score", "evals", "target_streak",
                        "stopped_by", "torch_rng", "numpy_rng"),
            "buffer": ()}
TAG = "__hhypidrl__"                              # reserved dict key of the tagged NumPy / TensorDict entries
UPGRADE = "python -m hhypidrl.checkpoints upgrade"
# ``python -m hhypidrl.checkpoints``: the package imports this module before runpy runs it as __main__
warnings.filterwarnings("ignore", message="'hhypidrl.checkpoints' found in sys.modules", category=RuntimeWarning)


class CheckpointError(RuntimeError):
    """A checkpoint file is missing, unreadable, corrupt, unsafe, or of another kind than expected."""


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 22) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


# ---------------------------------------------------------------------------------------------- plain data
def to_plain(obj):
    """``obj`` with every NumPy array / scalar and TensorDict replaced by plain data that ``torch.load`` reads
    with ``weights_only=True`` (containers are rebuilt only where something inside changed)."""
    if isinstance(obj, np.ndarray):
        if obj.dtype.hasobject:
            raise TypeError(f"a NumPy array of dtype {obj.dtype} cannot be saved safely (it holds Python objects)")
        raw = np.ascontiguousarray(obj).reshape(-1).view(np.uint8)
        return {TAG: "ndarray", "dtype": obj.dtype.str, "shape": list(obj.shape), "data": torch.from_numpy(raw.copy())}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, TensorDictBase):
        if type(obj) is not TensorDict:
            obj = obj.to_tensordict()
        fields = {}
        for key, value in obj.items():
            if not isinstance(value, (torch.Tensor, TensorDictBase)):
                raise TypeError(f"TensorDict entry {key!r} of type {type(value).__name__} cannot be saved safely")
            fields[key] = to_plain(value.cpu())
        return {TAG: "tensordict", "batch_size": list(obj.batch_size), "fields": fields}
    if type(obj) in (dict, OrderedDict):
        if TAG in obj:
            raise TypeError(f"the key {TAG!r} is reserved in checkpoints")
    return _map_containers(obj, to_plain)


def from_plain(obj):
    """The inverse of :func:`to_plain`."""
    if type(obj) in (dict, OrderedDict):
        tag = obj.get(TAG)
        if tag == "ndarray":
            dtype = np.dtype(obj["dtype"])
            if dtype.hasobject:
                raise ValueError(f"a NumPy array of dtype {dtype} is refused")
            data = obj["data"]
            if not isinstance(data, torch.Tensor) or data.dtype != torch.uint8 or data.dim() != 1:
                raise ValueError("a NumPy array entry must hold a 1-D uint8 tensor")
            return data.numpy().view(dtype).reshape(obj["shape"]).copy()
        if tag == "tensordict":
            return TensorDict({k: from_plain(v) for k, v in obj["fields"].items()}, batch_size=obj["batch_size"])
        if tag is not None:
            raise ValueError(f"unknown tagged entry {tag!r}")
    return _map_containers(obj, from_plain)


def _map_containers(obj, fn):
    """``obj`` with ``fn`` applied to the entries of a dict / OrderedDict / list / tuple (the object itself where no
    entry changes; a state dict keeps its ``_metadata``, the module version record); anything else as it is."""
    if type(obj) in (dict, OrderedDict):
        items = {k: fn(v) for k, v in obj.items()}
        if all(items[k] is v for k, v in obj.items()):
            return obj
        new = type(obj)(items)
        if hasattr(obj, "_metadata"):
            new._metadata = obj._metadata
        return new
    if type(obj) in (list, tuple):
        items = [fn(v) for v in obj]
        return obj if all(a is b for a, b in zip(items, obj)) else type(obj)(items)
    return obj


# ---------------------------------------------------------------------------------------------- writing
def _payload(obj, what: str) -> io.BytesIO:
    """``torch.save`` of ``to_plain(obj)``, refused (``TypeError``) if ``weights_only`` loading would refuse it."""
    buf = io.BytesIO()
    torch.save(to_plain(obj), buf)
    buf.seek(0)
    unsafe = torch.serialization.get_unsafe_globals_in_checkpoint(buf)
    if unsafe:                                    # never write a file that the safe loader would refuse
        raise TypeError(f"{what} holds objects that weights_only loading refuses ({', '.join(unsafe)}); save plain "
                        "tensors, dicts, lists, strings and numbers (NumPy arrays and TensorDicts are converted)")
    return buf


def _write_container(buf: io.BytesIO, kind: str, path: Path) -> None:
    """Header, then the payload (not copied), to a temporary file renamed onto ``path`` (atomic)."""
    payload = buf.getbuffer()
    try:
        header = json.dumps({"kind": kind, "payload_bytes": len(payload),
                             "sha256": hashlib.sha256(payload).hexdigest()}, sort_keys=True).encode()
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as f:
            f.write(_PREFIX.pack(MAGIC, VERSION, len(header)) + header)
            f.write(payload)
    finally:
        payload.release()
    os.replace(tmp, path)


def _write_atomic(data: bytes, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def save_checkpoint(obj, path: str | os.PathLike, kind: str) -> None:
    """Write ``obj`` as a ``kind`` checkpoint (format 2), atomically (temporary file, then rename)."""
    if kind not in KINDS:
        raise ValueError(f"checkpoint kind must be one of {KINDS}, got {kind!r}")
    _write_container(_payload(obj, f"the {kind} checkpoint"), kind, Path(path))


# ---------------------------------------------------------------------------------------------- reading
class _Window(io.RawIOBase):
    """A read-only, seekable file over a slice of a buffer (the payload), so it is not copied."""

    def __init__(self, view: memoryview):
        super().__init__()
        self._view, self._pos = view, 0

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def tell(self) -> int:
        return self._pos

    def seek(self, offset: int, whence: int = 0) -> int:
        base = (0, self._pos, len(self._view))[whence]
        self._pos = max(0, base + offset)
        return self._pos

    def readinto(self, b) -> int:
        n = max(0, min(len(b), len(self._view) - self._pos))
        b[:n] = self._view[self._pos:self._pos + n]
        self._pos += n
        return n


def _first_line(err: BaseException) -> str:
    """One line out of a (multi-line) loading error: for ``weights_only``'s refusal, the global it refused."""
    text = str(err)
    found = re.search(r"GLOBAL ([\w.]+)", text)
    if found:
        return f"it calls {found.group(1)}, which weights_only loading refuses"
    found = re.search(r"WeightsUnpickler error: ([^\n]*)", text)
    if found:
        return found.group(1).strip()[:200]
    lines = text.strip().splitlines()
    return f"{type(err).__name__}: {lines[0][:200] if lines else ''}".strip()


def _not_a_file(path: Path, want: str, hint: str) -> CheckpointError:
    if path.is_dir():
        if (path / "config.json").is_file():
            if (path / "best_model.zip").is_file():
                return CheckpointError(f"{path}: is a Stable-Baselines3 run folder (recipes/sb3_leader.py), not "
                                       f"{want} checkpoint")
            best = path / "best.pt"
            if best.is_file():
                return CheckpointError(f"{path}: is a run folder; pass its best.pt ({best})")
            return CheckpointError(f"{path}: is a run folder without a best.pt yet (it has not finished its first "
                                   "evaluation)")
        return CheckpointError(f"{path}: is a directory, not {want} checkpoint file")
    return CheckpointError(f"{path}: no such checkpoint file{f' ({hint})' if hint else ''}")


_OLD_ALLOWED = ("tensordict._reductions._make_td", "tensordict._td.TensorDict", "numpy.ndarray", "numpy.dtype",
                "numpy.core.multiarray._reconstruct", "numpy._core.multiarray._reconstruct", "numpy.dtypes.")


def _legacy(path: Path, data: bytes) -> tuple[str, str | None] | None:
    """``(format description, kind or None)`` of a file in an older format, found without unpickling it (the
    pickle's opcodes are read as data), or ``None`` if it is not a torch file."""
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            pkl = next((n for n in z.namelist() if n.endswith("/data.pkl") or n == "data.pkl"), None)
            if pkl is None:
                return None
            ops = list(pickletools.genops(z.read(pkl)))
        calls = torch.serialization.get_unsafe_globals_in_checkpoint(io.BytesIO(data))
    except Exception:  # noqa: BLE001 - not a zip, or a damaged one
        return None
    code = sorted(c for c in calls if not c.startswith(_OLD_ALLOWED))
    if code:
        return f"a torch pickle that calls {', '.join(code[:3])} when opened", None
    strings = [arg for op, arg, _ in ops if isinstance(arg, str) and "UNICODE" in op.name]
    if FORMAT in strings and "payload" in strings and "sha256" in strings and "kind" in strings:
        i = strings.index("kind")
        kind = strings[i + 1] if i + 1 < len(strings) and strings[i + 1] in KINDS else None
        return "the old hhypidrl format 1 (a torch pickle with its hash inside)", kind
    found = set(strings)
    kind = ("leader" if "actor" in found else "followers" if "actors" in found else
            "trainer" if "learner" in found else
            "buffer" if {"len", "capacity", "writer"} <= found else None)
    if kind is None:
        return "a torch file that is not an hhypidrl checkpoint", None
    return "the old hhypidrl format 0 (a bare torch pickle)", kind


def read_header(path: str | os.PathLike, data: bytes | None = None) -> dict:
    """The header of a format-2 file (``version``, ``kind``, ``payload_bytes``, ``sha256``, ``offset``), checked
    for shape; a :class:`CheckpointError` for anything else."""
    path = Path(path)
    if data is None:
        data = path.read_bytes()
    if data[:len(MAGIC)] != MAGIC:
        raise CheckpointError(f"{path}: not an hhypidrl checkpoint (no {MAGIC.decode()} header)")
    if len(data) < _PREFIX.size:
        raise CheckpointError(f"{path}: truncated ({len(data)} bytes, not even a header); copy it again")
    _, version, hlen = _PREFIX.unpack_from(data)
    if version != VERSION:
        newer = "a newer" if version > VERSION else "an unknown"
        raise CheckpointError(f"{path}: checkpoint format {version}, written by {newer} hhypidrl (this one reads "
                              f"format {VERSION})")
    if hlen > _MAX_HEADER or _PREFIX.size + hlen > len(data):
        raise CheckpointError(f"{path}: truncated or corrupt checkpoint header")
    try:
        header = json.loads(data[_PREFIX.size:_PREFIX.size + hlen].decode())
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise CheckpointError(f"{path}: corrupt checkpoint header (not JSON)") from None
    if (not isinstance(header, dict) or set(header) != {"kind", "payload_bytes", "sha256"}
            or not isinstance(header["payload_bytes"], int) or header["payload_bytes"] < 0
            or not isinstance(header["sha256"], str) or len(header["sha256"]) != 64):
        raise CheckpointError(f"{path}: corrupt checkpoint header ({str(header)[:80]})")
    return {"version": version, **header, "offset": _PREFIX.size + hlen}


def _verified_payload(path: Path, data: bytes, kind: str | None, want: str) -> memoryview:
    """The payload of a format-2 file after the header, kind, length and hash checks (nothing deserialised)."""
    header = read_header(path, data)
    found = header["kind"]
    if kind is not None and found != kind:
        what = KIND_NAMES.get(found, repr(found)) if isinstance(found, str) else repr(found)
        raise CheckpointError(f"{path}: is {what} checkpoint, expected {want}")
    n, start = header["payload_bytes"], header["offset"]
    if len(data) - start != n:
        state = "truncated" if len(data) - start < n else "longer than its header says"
        raise CheckpointError(f"{path}: {state} ({len(data) - start} payload bytes, the header says {n}); "
                              "copy it again")
    payload = memoryview(data)[start:]
    if hashlib.sha256(payload).hexdigest() != header["sha256"]:
        raise CheckpointError(f"{path}: corrupt checkpoint (its contents do not match the SHA-256 stored in it)")
    return payload


def verify_checkpoint(path: str | os.PathLike, kind: str) -> None:
    """Check a format-2 ``kind`` file as :func:`load_checkpoint` does before deserialising (magic, version, header,
    kind, length, SHA-256), without reading its payload; a :class:`CheckpointError` naming the file."""
    path = Path(path)
    data = path.read_bytes()
    if data[:len(MAGIC)] != MAGIC:
        raise CheckpointError(f"{path}: not a format-{VERSION} checkpoint (it was not opened); convert it with: "
                              f"{UPGRADE} {path}")
    _verified_payload(path, data, kind, KIND_NAMES[kind])


def _check_layout(path: Path, obj, kind: str, want: str):
    inner = obj["policy"] if kind == "leader" and isinstance(obj, dict) and isinstance(obj.get("policy"), dict) \
        else obj
    if not isinstance(inner, dict):
        raise CheckpointError(f"{path}: is {want} checkpoint holding {type(inner).__name__}, not a dict")
    missing = [k for k in REQUIRED[kind] if k not in inner]
    if missing:
        raise CheckpointError(f"{path}: is {want} checkpoint without {', '.join(map(repr, missing))} (written by an "
                              "older or other program); it cannot be used")
    return obj


def load_checkpoint(path: str | os.PathLike, kind: str, *, hint: str = ""):
    """The object saved in ``path``, checked to be a whole, safe ``kind`` checkpoint (``hint``: how to get one)."""
    path = Path(path)
    want = KIND_NAMES[kind]
    if not path.is_file():
        raise _not_a_file(path, want, hint)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise CheckpointError(f"{path}: cannot be read ({err.strerror})") from None
    if data[:len(MAGIC)] != MAGIC:
        old = _legacy(path, data)
        if old is None:
            raise CheckpointError(f"{path}: not a readable checkpoint, expected {want} (no {MAGIC.decode()} header: "
                                  "not a file hhypidrl wrote)")
        fmt, found = old
        if found is None:
            raise CheckpointError(f"{path}: not a readable checkpoint, expected {want}: it is {fmt}; it was not "
                                  "opened")
        other = "" if found == kind else f" (expected {want})"
        raise CheckpointError(f"{path}: is {KIND_NAMES[found]} checkpoint in {fmt}{other}; it was not opened, as "
                              f"unpickling can run code. Convert it once with: {UPGRADE} {path}")
    payload = _verified_payload(path, data, kind, want)
    try:
        obj = torch.load(_Window(payload), map_location="cpu", weights_only=True)
        obj = from_plain(obj)
    except Exception as err:  # noqa: BLE001 - the unpickler raises many types for a foreign payload
        raise CheckpointError(f"{path}: refused, its payload is not plain data ({_first_line(err)}); nothing in it "
                              "was run") from None
    return _check_layout(path, obj, kind, want)


# ---------------------------------------------------------------------------------------------- upgrade
def _old_safe_globals() -> list:
    """What format-1 trainer states and old buffer files hold besides tensors: NumPy arrays (the NumPy random
    state) and TensorDicts (the buffer rows). Allowed only while ``upgrade`` reads such a file."""
    from tensordict._reductions import _make_td
    try:
        from numpy._core.multiarray import _reconstruct
    except ImportError:  # NumPy < 2
        from numpy.core.multiarray import _reconstruct
    dtypes = [type(np.dtype(c)) for c in "?bBhHiIlLqQefdgFD"]
    return [_reconstruct, np.ndarray, np.dtype, *dtypes, _make_td, TensorDict]


def _load_old(path: Path, data: bytes):
    """``(object, kind or None)`` of a format-0/1 file, read with ``weights_only=True`` only."""
    def load(buf: bytes):
        with torch.serialization.safe_globals(_old_safe_globals()):
            return torch.load(io.BytesIO(buf), map_location="cpu", weights_only=True)
    if not zipfile.is_zipfile(io.BytesIO(data)):
        raise CheckpointError(f"{path}: cannot be upgraded: not a torch file (hhypidrl never wrote other formats); it "
                              "was not opened")
    try:
        outer = load(data)
    except Exception as err:  # noqa: BLE001
        raise CheckpointError(f"{path}: cannot be upgraded: {_first_line(err)}; it was not opened, and it is not a "
                              "file hhypidrl wrote") from None
    if isinstance(outer, dict) and outer.get("format") == FORMAT:
        payload = outer.get("payload")
        if not isinstance(payload, bytes) or hashlib.sha256(payload).hexdigest() != outer.get("sha256"):
            raise CheckpointError(f"{path}: corrupt checkpoint (its contents do not match the SHA-256 stored in it)")
        try:
            inner = load(payload)
        except Exception as err:  # noqa: BLE001
            raise CheckpointError(f"{path}: cannot be upgraded: its payload is not plain data ({_first_line(err)}); "
                                  "nothing in it was run") from None
        return inner, outer.get("kind") if outer.get("kind") in KINDS else None
    old = _legacy(path, data)
    return outer, old[1] if old else None


def upgrade_file(path: str | os.PathLike, kind: str | None = None) -> str:
    """Rewrite an old-format checkpoint in format 2 (the same data; read with ``weights_only=True`` only), in place
    and atomically. Returns what was done; a :class:`CheckpointError` if it cannot be."""
    path = Path(path)
    if not path.is_file():
        raise _not_a_file(path, KIND_NAMES.get(kind, "a"), "")
    data = path.read_bytes()
    if data[:len(MAGIC)] == MAGIC:
        header = read_header(path, data)
        load_checkpoint(path, header["kind"])                     # whole and plain
        return f"{path}: already format {VERSION} ({KIND_NAMES[header['kind']]})"
    obj, found = _load_old(path, data)
    kind = kind or found
    if kind is None:
        raise CheckpointError(f"{path}: cannot be upgraded: not an hhypidrl checkpoint (no policy, trainer or buffer "
                              "layout)")
    _check_layout(path, obj, kind, KIND_NAMES[kind])
    if kind in ("leader", "followers"):                           # same weights, tensor by tensor
        obj = obj["policy"] if isinstance(obj.get("policy"), dict) else obj
    _write_container(_payload(obj, str(path)), kind, path)
    check = load_checkpoint(path, kind)
    if not _same(obj, check):
        raise CheckpointError(f"{path}: the upgraded file does not read back equal; restore it from a copy")
    return f"{path}: upgraded to format {VERSION} ({KIND_NAMES[kind]})"


def _same(a, b) -> bool:
    """Equal structure and values, tensors compared exactly (``torch.equal``)."""
    if isinstance(a, TensorDictBase):
        return isinstance(b, TensorDictBase) and a.batch_size == b.batch_size and _same(a.to_dict(), b.to_dict())
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b)
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b or (a != a and b != b)


def upgrade_run_folder(run_dir: str | os.PathLike) -> list[str]:
    """Upgrade every file a run folder's ``checkpoint.json`` names (and its ``best.pt``), then rewrite the hashes in
    ``checkpoint.json``, so the run can be resumed by this version."""
    run_dir = Path(run_dir)
    record_path = run_dir / "checkpoint.json"
    done = []
    if record_path.is_file():
        try:
            record = json.loads(record_path.read_text())
            files, hashes = dict(record["files"]), dict(record["sha256"])
        except (ValueError, KeyError, TypeError):
            raise CheckpointError(f"{record_path}: not a valid checkpoint record") from None
        kinds = {"state": "trainer", "buffer": "buffer", "best": None}
        for name, rel in files.items():
            full = run_dir / rel
            if not full.is_file():
                raise CheckpointError(f"{full}: missing ({name} of the checkpoint)")
            raw = full.read_bytes()
            if raw[:len(MAGIC)] != MAGIC and hashlib.sha256(raw).hexdigest() != hashes.get(name):
                raise CheckpointError(f"{full}: corrupt (its SHA-256 differs from the one in {record_path})")
            done.append(upgrade_file(full, kinds.get(name)))
            hashes[name] = sha256_file(full)
        record["sha256"] = hashes
        _write_atomic((json.dumps(record, indent=2) + "\n").encode(), record_path)
    if (run_dir / "best.pt").is_file():
        done.append(upgrade_file(run_dir / "best.pt"))
    if not done:
        raise CheckpointError(f"{run_dir}: no checkpoint.json or best.pt to upgrade")
    return done


def describe(path: str | os.PathLike) -> str:
    """One line: what the file is (format, kind, size), read without deserialising anything."""
    path = Path(path)
    if not path.is_file():
        raise _not_a_file(path, "a", "")
    data = path.read_bytes()
    if data[:len(MAGIC)] == MAGIC:
        h = read_header(path, data)
        if h["kind"] in KINDS:
            load_checkpoint(path, h["kind"])      # hash, then weights_only loading and the kind's layout
        else:
            _verified_payload(path, data, None, "")
        return f"{path}: format {h['version']}, {KIND_NAMES.get(h['kind'], repr(h['kind']))}, {h['payload_bytes']} " \
               f"payload bytes, SHA-256 {h['sha256'][:16]}… (verified)"
    old = _legacy(path, data)
    if old is None:
        return f"{path}: not an hhypidrl checkpoint"
    fmt, kind = old
    return f"{path}: {fmt}" + (f", {KIND_NAMES[kind]}; convert it with: {UPGRADE} {path}" if kind else "")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m hhypidrl.checkpoints",
                                description="Inspect or convert hhypidrl checkpoint files (nothing is unpickled "
                                            "beyond weights_only=True).")
    sub = p.add_subparsers(dest="command", required=True)
    up = sub.add_parser("upgrade", help="rewrite old-format files (format 0/1) in format 2, in place; a run folder: "
                                        "every file its checkpoint.json names, and its best.pt")
    up.add_argument("paths", nargs="+", type=Path)
    info = sub.add_parser("info", help="what each file is, verified, without deserialising it")
    info.add_argument("paths", nargs="+", type=Path)
    args = p.parse_args(argv)
    failed = 0
    for path in args.paths:
        try:
            if args.command == "info":
                print(describe(path))
            elif path.is_dir():
                print("\n".join(upgrade_run_folder(path)))
            else:
                print(upgrade_file(path))
        except CheckpointError as err:
            print(f"error: {err}", file=sys.stderr)
            failed += 1
    return 2 if failed else 0


if __name__ == "__main__":
    from hhypidrl.checkpoints import main as _main   # the package's copy of this module, not __main__'s
    sys.exit(_main())
