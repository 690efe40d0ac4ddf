"""PettingZoo front door: the followers of the formation task as a ``ParallelEnv``.

``hhypidrl.pettingzoo.parallel_env(**config)`` (PettingZoo's module convention; ``env(**config)`` is its
AEC form) takes the keyword arguments of :class:`hhypidrl.gym.formation.FormationGymEnv` (``config``,
``formation``, ``controller``, ``disturbance``, ``leader``, ``leader_checkpoint``, ``render_mode``,
``device``) and is a per-agent view of it: agents ``follower_0 ... follower_{N-1}``, each with its own
SPEC §6 observation ``[12 + 4(N-1)]``, its residual action ``[2]`` in ``[-1, 1]`` and its own reward.
The followers act together and an episode ends for all of them at once (the leader reached its
target or left the region, a collision, or the episode limit). Needs the ``[pettingzoo]`` extra.

What ``step`` and ``reset`` are given is checked (:mod:`hhypidrl.gym._driver`): ``actions`` is a dict with an
action for every live agent (PettingZoo's ``aec_to_parallel`` wrapper also indexes ``actions[agent]`` for each
one) and no other key, each of shape ``(2,)`` and finite; the seed is ``None`` or an int in ``[0, 2**32 - 1]``.
``reset(options=...)`` must be a dict or ``None``; the env takes no options, but PettingZoo's own API tests
pass an arbitrary key (``{"options": 1}``) and require it to be accepted, so unknown keys are ignored with a
warning naming them rather than refused (the Gymnasium envs refuse them).
"""
from __future__ import annotations

import warnings
from collections.abc import Mapping

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from .gym._driver import check_action, check_options
from .gym.formation import FormationGymEnv


def parallel_env(**config) -> "FormationParallelEnv":
    """The followers' ``ParallelEnv`` (keyword arguments: see the module docstring)."""
    return FormationParallelEnv(**config)


def env(**config):
    """The AEC form of :func:`parallel_env` (PettingZoo's ``parallel_to_aec``)."""
    return parallel_to_aec(parallel_env(**config))


class FormationParallelEnv(ParallelEnv):
    """``N`` followers on one formation world; a thin per-agent view of ``FormationGymEnv``."""

    metadata = {"name": "hhypidrl_formation_v0", "render_modes": ["rgb_array"], "render_fps": 10,
                "is_parallelizable": True}

    def __init__(self, **config):
        self.gym_env = FormationGymEnv(**config)
        n, dim = self.gym_env.observation_space.shape
        self.possible_agents = [f"follower_{i}" for i in range(n)]
        self.agents: list[str] = []
        self.render_mode = self.gym_env.render_mode
        self.metadata = {**self.metadata, "render_fps": self.gym_env.metadata["render_fps"]}
        self.state_space = self.gym_env.observation_space
        self._observation_spaces = {a: spaces.Box(-np.inf, np.inf, (dim,), dtype=np.float32)
                                    for a in self.possible_agents}
        self._action_spaces = {a: spaces.Box(-1.0, 1.0, (2,), dtype=np.float32) for a in self.possible_agents}
        self._obs: np.ndarray | None = None

    @property
    def config(self):
        return self.gym_env.config

    def observation_space(self, agent: str) -> spaces.Box:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self._action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None):
        if options:
            if not isinstance(options, Mapping):
                check_options(options, type(self).__name__)         # the one-line refusal of a non-dict
            warnings.warn(f"{type(self).__name__}.reset(options=...) takes no options; ignored "
                          f"{sorted(map(str, options))}", stacklevel=2)
        obs, _ = self.gym_env.reset(seed=seed)
        self.agents = list(self.possible_agents)
        self._obs = obs
        return {a: obs[i] for i, a in enumerate(self.agents)}, {a: {} for a in self.agents}

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("the episode is over (or never started): call reset()")
        if not isinstance(actions, Mapping):
            raise ValueError(f"actions must be a dict {{agent: action}} over {self.agents}, "
                             f"got {type(actions).__name__}")
        unknown = sorted(map(str, set(actions) - set(self.agents)))
        if unknown:
            raise ValueError(f"actions for unknown agent(s) {unknown}; the agents are {self.agents}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"the followers act together: actions missing for {missing} "
                             f"(the agents are {self.agents})")
        joint = np.stack([check_action(actions[a], self._action_spaces[a].shape, f"actions[{a!r}]")
                          for a in self.agents])
        obs, _, terminated, truncated, info = self.gym_env.step(joint)
        self._obs = obs
        agents = self.agents
        rewards = {a: float(info["follower_rewards"][i]) for i, a in enumerate(agents)}
        infos = {a: {"reward_terms": {k: float(v[i]) for k, v in info["reward_terms"].items()},
                     "position_error": float(info["position_error"][i]),
                     "spacing_error": float(info["spacing_error"][i]),
                     "reached": info["reached"], "collision": info["collision"], "outside": info["outside"]}
                 for i, a in enumerate(agents)}
        out = ({a: obs[i] for i, a in enumerate(agents)}, rewards, dict.fromkeys(agents, terminated),
               dict.fromkeys(agents, truncated), infos)
        if terminated or truncated:
            self.agents = []
        return out

    def state(self) -> np.ndarray:
        """The global state: every follower's observation ``[N, 12 + 4(N-1)]``."""
        if self._obs is None:
            raise RuntimeError("call reset() before state()")
        return self._obs

    def render(self):
        return self.gym_env.render()

    def close(self):
        self.gym_env.close()
