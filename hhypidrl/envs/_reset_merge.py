"""Partial-reset merge by rows: an equivalent, cheaper replacement for TorchRL's merge.

After ``_reset``, ``EnvBase.reset`` merges the fresh rows into the running tensordict with
``TensorDict.where`` over every leaf, which costs a full ``[B, ...]`` select per leaf however few
worlds ended (≈ 4 ms per call for the formation env's ~40 leaves at B = 4096; docs/performance.md).
:func:`merge_reset_rows` gathers and scatters only the reset rows, out of place like TorchRL, with
the same padding rule for keys present on one side only. :class:`RowResetMerge` plugs it into
``EnvBase``/``TransformedEnv`` for resets that are partial along a one-dimensional batch, and
leaves every other case (no mask, all rows, non-tensor leaves) to TorchRL.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase, unravel_key
from tensordict.utils import _unravel_key_to_tuple
from torchrl.envs import TransformedEnv


def partial_reset_rows(tensordict: TensorDictBase | None, reset_keys: list) -> torch.Tensor | None:
    """Indices of the rows a root ``"_reset"`` mask selects, or ``None`` where the fast path does
    not apply (no tensordict, batch not 1-D, no root mask, every row reset)."""
    if tensordict is None or tensordict.batch_dims != 1 or not reset_keys or reset_keys[0] != "_reset":
        return None
    mask = tensordict.get("_reset", None)
    if mask is None:
        return None
    mask = mask.reshape(mask.shape[0], -1).any(-1)
    if bool(mask.all()):
        return None
    return mask.nonzero().squeeze(-1)


def merge_reset_rows(tensordict: TensorDictBase, tensordict_reset: TensorDictBase, rows: torch.Tensor,
                     reset_keys: list) -> TensorDictBase | None:
    """``tensordict`` with ``rows`` taken from ``tensordict_reset`` (new tensors, inputs unchanged
    except that the reset keys are popped, as TorchRL does). Keys only in ``tensordict`` get zeros at
    ``rows``; keys only in ``tensordict_reset`` get zeros elsewhere (TorchRL's ``pad=0``). Returns
    ``None``, changing nothing, if a leaf is not a tensor."""
    reset_set = {unravel_key(k) for k in reset_keys}
    values = {}
    for key, src in tensordict_reset.items(True, True):
        if key in reset_set:
            continue
        dst = tensordict.get(key, None)
        if not isinstance(src, torch.Tensor) or (dst is not None and not isinstance(dst, torch.Tensor)):
            return None
        if dst is None:
            dst = torch.zeros_like(src)
        values[key] = dst.index_copy(0, rows, src.index_select(0, rows))
    for key, dst in tensordict.items(True, True):
        if key not in values and key not in reset_set:
            if not isinstance(dst, torch.Tensor):
                return None
            values[key] = dst.index_fill(0, rows, 0)
    for key in reset_keys:
        tensordict.pop(key, None)
    for key, value in values.items():
        tensordict._set_tuple(_unravel_key_to_tuple(key), value, inplace=False, validated=True, non_blocking=False)
    return tensordict


class RowResetMerge:
    """Mixin for ``EnvBase`` subclasses (and :class:`RowMergeTransformedEnv`): partial resets are
    merged by :func:`merge_reset_rows`; everything else goes through TorchRL unchanged."""

    def _reset_proc_data(self, tensordict, tensordict_reset):
        rows = partial_reset_rows(tensordict, self.reset_keys)
        if rows is None:
            return super()._reset_proc_data(tensordict, tensordict_reset)
        if not isinstance(self, TransformedEnv):  # TransformedEnv completes done keys in its _reset
            self._complete_done(self.full_done_spec, tensordict_reset)
        self._reset_check_done(tensordict, tensordict_reset)
        merged = merge_reset_rows(tensordict, tensordict_reset, rows, self.reset_keys)
        if merged is None:
            return super()._reset_proc_data(tensordict, tensordict_reset)
        return merged


class RowMergeTransformedEnv(RowResetMerge, TransformedEnv):
    """``TransformedEnv`` whose partial resets are merged by rows (see module docstring)."""
