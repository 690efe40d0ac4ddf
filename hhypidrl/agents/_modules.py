"""``TensorDictModule`` without tensordict 0.14's per-output ``TensorDict.from_any``.

``TensorDictModule`` writes every output through ``TensorDict.from_any``, which, for a plain tensor,
ends in ``importlib.util.find_spec("pandas")``: a search of ``sys.path`` on every call when pandas is
not installed (≈ 0.12 ms here; 7 calls per SAC update, more per collector step). For plain tensor
outputs this module writes them with ``set`` directly; anything else goes the usual way.
"""
from __future__ import annotations

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule


class TensorOutModule(TensorDictModule):
    """A ``TensorDictModule`` whose plain-tensor outputs skip ``TensorDict.from_any``."""

    def _write_to_tensordict(self, tensordict, tensors, tensordict_out=None, out_keys=None):
        if not all(isinstance(t, torch.Tensor) for t in tensors):
            return super()._write_to_tensordict(tensordict, tensors, tensordict_out, out_keys)
        out_keys = self.out_keys_source if out_keys is None else out_keys
        if len(tensors) != len(out_keys):
            raise RuntimeError(f"{len(tensors)} tensors for out_keys {out_keys}")
        if tensordict_out is None:
            if self.inplace is True:
                tensordict_out = tensordict
            elif self.inplace == "empty":
                tensordict_out = tensordict.empty()
            else:
                tensordict_out = TensorDict()
        for key, tensor in zip(out_keys, tensors):
            if key != "_":
                tensordict_out.set(key, tensor)
        return tensordict_out
