"""Stepping a batched TorchRL env from numpy actions, with Gymnasium's seeding and autoreset rules."""
from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import step_mdp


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

    def step(self, action) -> tuple[TensorDictBase, TensorDictBase]:
        """``(state, next)``: the tensordict the next step starts from (observations of every world) and
        the step's ``"next"`` outputs (rewards, flags, reward terms; stale for :attr:`fresh` worlds)."""
        if self.td is None:
            raise RuntimeError("call reset() before step()")
        act = torch.as_tensor(np.asarray(action, dtype=np.float32), device=self.env.device)
        if act.numel() != int(np.prod(self.action_shape)):
            raise ValueError(f"action has {act.numel()} values, expected shape {self.action_shape[1:]} per world")
        td = self.env.step(self.td.set(self.action_key, act.reshape(self.action_shape)))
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
