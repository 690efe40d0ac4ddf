"""Every follower of several formation envs as one row of a batch (issue 21: one shared-weight residual, any N).

A shared-weight residual acts on each follower alone, from the formation-general observation (11 values), so its
experience is one stream of per-follower transitions whatever the formation. :class:`FollowerRows` steps ``K``
formation envs (each with its own ``N`` and worlds, e.g. one per ``N`` with a formation pool) and shows their
``M = sum_k B_k N_k`` followers as the rows of one batch ``[M]``:

  ``observation [M, 11]``  ``action [M, 2]`` (the residual, in ``[-1, 1]``)  ``reward [M, 1]`` (the follower's own)
  ``done``, ``terminated``, ``truncated [M, 1]`` (its world's)  ``collision [M, 1]`` (its world's, for value targets
  that bootstrap through the leader's episode ends)

Rows are ordered env by env, world by world, follower by follower. A world resets when any of its rows is asked to
(its rows end together). The sub-envs' states live on the wrapper, as a simulator's would: :meth:`get_state` and
:meth:`set_state` carry them (and the sub-envs' generators) across a checkpoint. ``on_step(k, next)`` is called
with each sub-env's ``"next"`` tensordict after every step (to score finished episodes).
"""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

GROUP = "followers"


class _Generators:
    """The sub-envs' generators behind one ``get_state`` / ``set_state`` (what the trainer's checkpoint saves)."""

    def __init__(self, envs):
        self.envs = envs

    def get_state(self) -> torch.Tensor:
        return torch.stack([_base(e).rng.get_state() for e in self.envs])

    def set_state(self, state: torch.Tensor) -> None:
        for e, s in zip(self.envs, state):
            _base(e).rng.set_state(s.clone())


def _base(env):
    return getattr(env, "base_env", env)


class FollowerRows(EnvBase):
    """The followers of ``envs`` (formation envs with the ``"general"`` observation) as rows ``[M]`` of one env."""

    batch_locked = True

    def __init__(self, envs: list[EnvBase], *, on_step=None, device=None):
        if not envs:
            raise ValueError("FollowerRows needs at least one formation env")
        shapes = [tuple(e.observation_spec[GROUP, "observation"].shape) for e in envs]
        if any(len(s) != 3 for s in shapes) or len({s[-1] for s in shapes}) != 1:
            raise ValueError(f"FollowerRows needs formation envs with one observation width, [B, N, D]; got {shapes}")
        self.envs = list(envs)
        self.shapes = [s[:2] for s in shapes]
        self.sizes = [b * n for b, n in self.shapes]
        rows = sum(self.sizes)
        super().__init__(device=device or envs[0].device, batch_size=torch.Size([rows]))
        self.on_step = on_step
        self.obs_dim = shapes[0][-1]
        self.rng = _Generators(self.envs)
        self._states: list[TensorDictBase | None] = [None] * len(self.envs)
        dev, m = self.device, rows
        flag = lambda: Categorical(2, shape=(m, 1), dtype=torch.bool, device=dev)  # noqa: E731
        self.observation_spec = Composite(observation=Unbounded(shape=(m, self.obs_dim), device=dev),
                                          collision=flag(), shape=(m,), device=dev)
        self.action_spec = Bounded(low=-1.0, high=1.0, shape=(m, 2), device=dev)
        self.reward_spec = Unbounded(shape=(m, 1), device=dev)
        self.done_spec = Composite(done=flag(), terminated=flag(), truncated=flag(), shape=(m,), device=dev)

    def _set_seed(self, seed: int | None) -> None:
        for k, env in enumerate(self.envs):
            env.set_seed(None if seed is None else int(seed) + 7919 * k)

    def _rows(self, per_env: list[torch.Tensor]) -> torch.Tensor:
        return torch.cat([t.reshape(-1, *t.shape[2:]) for t in per_env], 0)

    def _view(self, states: list[TensorDictBase]) -> dict[str, torch.Tensor]:
        """The row keys of the sub-envs' (next) states."""
        def world(key, k, td):
            return td.get(key).unsqueeze(1).expand(*self.shapes[k], 1)
        out = {"observation": self._rows([td.get((GROUP, "observation")) for td in states]),
               "collision": self._rows([world("collision", k, td) for k, td in enumerate(states)])}
        for key in ("done", "terminated", "truncated"):
            out[key] = self._rows([world(key, k, td) for k, td in enumerate(states)])
        return out

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        masks = [None] * len(self.envs) if mask is None else mask.view(-1).split(self.sizes)
        for k, (env, m) in enumerate(zip(self.envs, masks)):
            state = self._states[k]
            if state is None or m is None:
                self._states[k] = env.reset()
                continue
            worlds = m.view(self.shapes[k]).any(-1)
            if not worlds.any():
                continue
            b, n = self.shapes[k]
            state = state.clone(False)
            state.set("_reset", worlds.view(b, 1))
            state.set((GROUP, "_reset"), worlds.view(b, 1, 1).expand(b, n, 1).clone())
            self._states[k] = env.reset(state).exclude("_reset", (GROUP, "_reset"))
        view = self._view(self._states)
        return TensorDict(view, batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = tensordict.get("action").split(self.sizes)
        nexts, rewards = [], []
        for k, (env, a) in enumerate(zip(self.envs, actions)):
            state = self._states[k].clone(False)
            state.set((GROUP, "action"), a.view(*self.shapes[k], 2))
            nxt = env.step(state).get("next")
            if self.on_step is not None:
                self.on_step(k, nxt)
            nexts.append(nxt)
            rewards.append(nxt.get((GROUP, "reward")))
        self._states = nexts
        return TensorDict({**self._view(nexts), "reward": self._rows(rewards)}, batch_size=self.batch_size,
                          device=self.device)

    def get_state(self) -> dict:
        """The sub-envs' current states (on the CPU) and generators: what a checkpoint needs to resume the same run."""
        return {"states": [None if s is None else s.cpu().clone() for s in self._states],
                "rng": self.rng.get_state()}

    def set_state(self, saved: dict) -> None:
        """Restore :meth:`get_state`'s output (after the collector's own reset)."""
        self._states = [None if s is None else s.to(self.device) for s in saved["states"]]
        self.rng.set_state(saved["rng"])
