"""Stable-Baselines3 models as TensorDict policies, so our evaluator (:mod:`hhypidrl.leader_eval`) scores them
on the same seeded episodes as our own agents. SB3 itself is only needed to build the model."""
from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase


class SB3Policy(TensorDictModuleBase):
    """Reads ``in_key [B, ...]``, writes ``out_key [B, ...]``: the model's deterministic action from SB3's
    public ``policy.predict`` (which also maps the squashed output onto the action ``Box``)."""

    def __init__(self, model, in_key="observation", out_key="action"):
        super().__init__()
        self.model = model
        self.in_keys, self.out_keys = [in_key], [out_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.in_keys[0])
        action, _ = self.model.policy.predict(obs.detach().cpu().numpy(), deterministic=True)
        tensordict.set(self.out_keys[0], torch.as_tensor(np.asarray(action, dtype=np.float32), device=obs.device))
        return tensordict


def load_sb3_parameters(model, path, *, sha256: str | None = None) -> None:
    """Set ``model``'s weights (its policy and optimisers) from an SB3 ``.zip`` without unpickling anything.

    SB3's ``SAC.load`` rebuilds the model from the zip's ``data`` entry, which is a cloudpickle (code runs when it is
    read). Here ``data`` is never read: ``model`` is built by the caller (same algorithm, spaces and ``net_arch``) and
    only the zip's ``*.pth`` state dicts are read, with ``torch.load(..., weights_only=True)``. With ``sha256`` the
    file's raw bytes are checked against it first (the zip's CRC-32 of each entry is checked on every read). Any
    problem is a :class:`~hhypidrl.checkpoints.CheckpointError` naming the file."""
    import io
    import zipfile
    from pathlib import Path

    from ..checkpoints import CheckpointError, _first_line, sha256_file

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such Stable-Baselines3 model file" + (" (a directory)" if path.is_dir() else ""))
    if sha256 is not None and sha256_file(path) != sha256:
        raise CheckpointError(f"{path}: corrupt or replaced (its SHA-256 differs from the one recorded when it was saved)")
    params = {}
    expected = set(model._get_torch_save_params()[0])           # e.g. policy, actor.optimizer, critic.optimizer
    try:
        with zipfile.ZipFile(path) as archive:
            names = [n for n in archive.namelist() if n.endswith(".pth") and n not in ("pytorch_variables.pth",
                                                                                     "tensors.pth")]
            if "policy.pth" not in names:
                raise CheckpointError(f"{path}: not a Stable-Baselines3 model (no policy.pth in the zip)")
            if {n[:-len(".pth")] for n in names} != expected:
                raise CheckpointError(f"{path}: holds {sorted(names)}, this model needs "
                                      f"{sorted(n + '.pth' for n in expected)}")
            for name in names:
                params[name[:-len(".pth")]] = torch.load(io.BytesIO(archive.read(name)), map_location="cpu",
                                                         weights_only=True)
    except CheckpointError:
        raise
    except zipfile.BadZipFile as err:
        raise CheckpointError(f"{path}: not a readable Stable-Baselines3 model ({err})") from None
    except Exception as err:  # noqa: BLE001 - the unpickler raises many types for a foreign payload
        raise CheckpointError(f"{path}: refused, a state dict in it is not plain data ({_first_line(err)}); nothing "
                              "in it was run") from None
    try:
        model.set_parameters(params, exact_match=True, device=model.device)
    except Exception as err:  # noqa: BLE001 - SB3/torch raise KeyError, RuntimeError, ValueError for a mismatch
        raise CheckpointError(f"{path}: does not fit this model ({type(err).__name__}: "
                              f"{str(err).splitlines()[0] if str(err) else ''})") from None
