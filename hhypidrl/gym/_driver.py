"""Stepping a batched TorchRL env from numpy actions, with Gymnasium's seeding and autoreset rules, and the
checks every front door makes on what it is given (:func:`check_action`, :func:`check_seed`,
:func:`check_options`, :func:`check_num_envs`): a bad value is one ``ValueError`` naming what was wrong,
never a silent reshape, cast or NaN that spreads through the episode."""
from __future__ import annotations

from collections.abc import Mapping

import gymnasium
import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import step_mdp

SEED_MAX = 2 ** 32 - 1


class ResetNeeded(gymnasium.error.ResetNeeded, RuntimeError):
    """``step`` before the first ``reset()``, or after the episode ended (Gymnasium's ``ResetNeeded``, also a
    ``RuntimeError``)."""


def check_action(action, shape: tuple, what: str = "action", low: float = -1.0, high: float = 1.0) -> np.ndarray:
    """``action`` as a float32 array of exactly ``shape``, every entry finite, clipped to ``[low, high]`` (the
    action space; the envs clip there too, so this only keeps huge float64 values from overflowing float32).

    Refused with a ``ValueError``: another shape (even with the same number of values: a transposed batch
    would mix the worlds up), non-numbers (strings, bools, objects, ragged lists), and NaN or infinite
    entries (named by index: they would make every later observation and reward NaN)."""
    shape = tuple(int(s) for s in shape)
    if isinstance(action, torch.Tensor):
        action = action.detach().cpu().numpy()
    try:
        arr = np.asarray(action)
    except (ValueError, TypeError) as err:
        raise ValueError(f"{what} must be an array of numbers of shape {shape}, got {type(action).__name__} "
                         f"({str(err).splitlines()[0] if str(err) else err})") from None
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"{what} must be numbers (an int or float array of shape {shape}), got dtype {arr.dtype}")
    if arr.shape != shape:
        swapped = len(shape) > 1 and sorted(arr.shape) == sorted(shape)
        hint = " (transposed? the axes are in another order)" if swapped else ""
        raise ValueError(f"{what} must have shape {shape}, got {arr.shape}{hint}")
    bad = ~np.isfinite(arr)
    if bad.any():
        where = np.argwhere(bad)
        named = [f"{what}[{', '.join(map(str, idx))}] = {arr[tuple(idx)]}" for idx in where[:4]]
        more = f" and {len(where) - 4} more" if len(where) > 4 else ""
        raise ValueError(f"{what} must be finite: {', '.join(named)}{more}")
    return np.clip(arr, low, high).astype(np.float32, copy=False)


def check_seed(seed) -> int | None:
    """``None`` or an int in ``[0, 2**32 - 1]`` (NumPy ints too; bools and floats refused)."""
    if seed is None:
        return None
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or not 0 <= seed <= SEED_MAX:
        raise ValueError(f"seed must be None or an int in [0, {SEED_MAX}], got {seed!r}")
    return int(seed)


def check_options(options, owner: str, allowed: tuple = ()) -> dict:
    """``reset(options=...)``: ``None`` or a dict whose keys are among ``allowed``."""
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise ValueError(f"{owner}.reset(options=...) must be a dict or None, got {type(options).__name__}")
    unknown = sorted(map(str, set(options) - set(allowed)))
    if unknown:
        takes = f"allowed: {sorted(allowed)}" if allowed else "it takes none: the episode is set by seed and config"
        raise ValueError(f"{owner}.reset(options=...): unknown option(s) {unknown}; {takes}")
    return dict(options)


def check_num_envs(num_envs, owner: str) -> int:
    """``num_envs``: an int >= 1 (NumPy ints too; bools and floats refused, not rounded)."""
    if isinstance(num_envs, (bool, np.bool_)) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
        raise ValueError(f"{owner}: num_envs must be an int >= 1, got {num_envs!r}")
    return int(num_envs)


class TorchEnvDriver:
    """Holds the running tensordict of a batched env (batch ``[B]``) between Gymnasium calls.

    ``step`` writes the action at ``action_key``, steps every world, and resets the worlds that ended on
    the previous step (Gymnasium's next-step autoreset): for them the step's result is their first
    observation, and :attr:`fresh` marks them so the caller reports reward 0 and no termination. The
    env itself does all dynamics, observation transforms and partial resets.
    """

    def __init__(self, env: EnvBase, action_key):
        self.env, self.action_key = env, action_key
        self.batch = int(env.batch_size[0])
        self.action_shape = tuple(env.full_action_spec[action_key].shape)
        self.td: TensorDictBase | None = None
        self.fresh = torch.zeros(self.batch, dtype=torch.bool, device=env.device)
        self.ended = self.fresh.clone()

    def reset(self, seed: int) -> TensorDictBase:
        """Seed the env's generator and reset every world."""
        self.env.set_seed(int(seed))
        self.td = self.env.reset()
        self.fresh = torch.zeros_like(self.fresh)
        self.ended = torch.zeros_like(self.ended)
        return self.td

    def step(self, action, single: bool = False) -> tuple[TensorDictBase, TensorDictBase]:
        """``action``: the batch's ``actions [B, ...]``, or with ``single`` one world's ``action [...]`` (batch
        ``[1]``); checked by :func:`check_action`.

        ``(state, next)``: the tensordict the next step starts from (observations of every world) and
        the step's ``"next"`` outputs (rewards, flags, reward terms; stale for :attr:`fresh` worlds)."""
        if self.td is None:
            raise ResetNeeded("call reset() before step()")
        if single:
            checked = check_action(action, self.action_shape[1:], "action")[None]
        else:
            checked = check_action(action, self.action_shape, "actions")
        act = torch.as_tensor(checked, device=self.env.device)
        td = self.env.step(self.td.set(self.action_key, act))
        state = step_mdp(td)
        restart = self.ended
        if bool(restart.any()):
            for key in self.env.reset_keys:
                shape = self.env.full_done_spec[_done_key(key)].shape
                state.set(key, restart.view(-1, *([1] * (len(shape) - 1))).expand(shape).clone())
            state = self.env.reset(state)
        nxt = td.get("next")
        self.fresh = restart
        self.ended = nxt.get("done").view(-1) & ~restart
        self.td = state
        return state, nxt

    def flags(self, nxt: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """``terminated, truncated [B]`` of a step, False for :attr:`fresh` worlds."""
        keep = ~self.fresh
        return nxt.get("terminated").view(-1) & keep, nxt.get("truncated").view(-1) & keep


def _done_key(reset_key):
    """The done key beside a reset key: ``"_reset"`` -> ``"done"``, ``(g, "_reset")`` -> ``(g, "done")``."""
    return "done" if reset_key == "_reset" else (*reset_key[:-1], "done")


def to_numpy(x: torch.Tensor) -> np.ndarray:
    return x.detach().cpu().numpy()


def draw_seed(np_random: np.random.Generator) -> int:
    """A torch seed from Gymnasium's ``np_random`` (for resets without a seed)."""
    return int(np_random.integers(0, 2**31 - 1))
