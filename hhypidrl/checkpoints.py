"""Checkpoint files that say what they hold and prove they are whole.

A policy or trainer file is ``torch.save``d as ``{"format": "hhypidrl", "kind": ..., "sha256": ...,
"payload": bytes}``: the payload is the ``torch.save`` of the real object, and its SHA-256 is checked on
load, so a flipped bit, a truncated copy or the wrong kind of file is a one-line error naming the file
instead of a silent load or an ``UnpicklingError``. Files written before this format (no hash) still
load; their kind is read from their keys.
"""
from __future__ import annotations

import hashlib
import io
import os
from pathlib import Path

import torch

FORMAT = "hhypidrl"
KINDS = ("leader", "followers", "trainer")
KIND_NAMES = {"leader": "a leader policy", "followers": "a follower policy", "trainer": "a trainer state"}


class CheckpointError(RuntimeError):
    """A checkpoint file is missing, unreadable, corrupt, or of another kind than expected."""


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 22) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def save_checkpoint(obj, path: str | os.PathLike, kind: str) -> None:
    """Write ``obj`` as a ``kind`` checkpoint with its hash, atomically (temporary file, then rename)."""
    if kind not in KINDS:
        raise ValueError(f"checkpoint kind must be one of {KINDS}, got {kind!r}")
    buf = io.BytesIO()
    torch.save(obj, buf)
    payload = buf.getvalue()
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"format": FORMAT, "kind": kind, "sha256": hashlib.sha256(payload).hexdigest(), "payload": payload},
               tmp)
    os.replace(tmp, path)


def _legacy_kind(obj) -> str | None:
    if not isinstance(obj, dict):
        return None
    if "policy" in obj and isinstance(obj["policy"], dict):
        obj = obj["policy"]
    if "actor" in obj:
        return "leader"
    if "actors" in obj:
        return "followers"
    if "learner" in obj:
        return "trainer"
    return None


def load_checkpoint(path: str | os.PathLike, kind: str, *, hint: str = ""):
    """The object saved in ``path``, checked to be a whole ``kind`` checkpoint (``hint``: how to get one)."""
    path = Path(path)
    want = KIND_NAMES[kind]
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file{f' ({hint})' if hint else ''}")
    try:
        outer = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # noqa: BLE001 - pickle/zip readers raise many types for a damaged file
        raise CheckpointError(f"{path}: not a readable checkpoint, expected {want} "
                              f"({type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''})") from None
    if isinstance(outer, dict) and outer.get("format") == FORMAT:
        payload = outer.get("payload")
        if not isinstance(payload, bytes) or hashlib.sha256(payload).hexdigest() != outer.get("sha256"):
            raise CheckpointError(f"{path}: corrupt checkpoint (its contents do not match the SHA-256 stored in it)")
        if outer.get("kind") != kind:
            raise CheckpointError(f"{path}: is {KIND_NAMES.get(outer.get('kind'), repr(outer.get('kind')))} "
                                  f"checkpoint, expected {want}")
        return torch.load(io.BytesIO(payload), map_location="cpu", weights_only=False)
    found = _legacy_kind(outer)
    if found != kind:
        what = f"is {KIND_NAMES[found]} checkpoint" if found else "is not an hhypidrl checkpoint"
        raise CheckpointError(f"{path}: {what}, expected {want}")
    return outer
