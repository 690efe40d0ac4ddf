"""``hhypidrl/LeaderNav-v0``: the leader's navigation task as a Gymnasium env and a Gymnasium vector env.

Both drive :func:`hhypidrl.envs.make_leader_env` (``AckermannNavEnv`` + ``LeaderObservationNorm``), so the
observation is exactly the one our SAC leader and our evaluator see: the paper's 8 normalised values
``[x/(2W-1), y/(2H-1), theta/pi, v/v_max, dx/W, dy/H, D/sqrt(W^2+H^2), psi/pi]``. The action is
``[a, delta]`` in ``[-1, 1]`` (acceleration and steering target). ``terminated``: the target is reached
or the leader left the region; ``truncated``: the episode limit (``world.max_steps``). ``info`` holds
the step's reward terms and the ``reached`` / ``outside`` flags.

What they are given is checked (:mod:`hhypidrl.gym._driver`), each bad value one ``ValueError`` naming it: the
action must have exactly the action space's shape (``(2,)``, ``(B, 2)`` for the vector env: never reshaped)
and be finite; the seed ``None`` or an int in ``[0, 2**32 - 1]``; ``reset(options=...)`` takes no keys;
``num_envs`` an int >= 1. The single env refuses ``step`` after its episode ended (``ResetNeeded``: call
``reset()``); the vector envs reset their worlds themselves (next-step autoreset).
"""
from __future__ import annotations

import math

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..config import LeaderEnvConfig
from ..envs.factory import make_leader_env
from ..envs.leader import REWARD_TERMS
from ..observations import leader_obs_scale
from ._driver import (ResetNeeded, TorchEnvDriver, check_num_envs, check_options, check_seed, draw_seed,
                      to_numpy)

INFO_FLAGS = ("reached", "outside")


def leader_config(config: LeaderEnvConfig | dict | None) -> LeaderEnvConfig:
    """A ``LeaderEnvConfig`` from itself, a nested dict (validated) or ``None`` (the paper's)."""
    if config is None:
        return LeaderEnvConfig()
    if isinstance(config, dict):
        return LeaderEnvConfig.from_dict(config)
    if not isinstance(config, LeaderEnvConfig):
        raise TypeError(f"config must be a LeaderEnvConfig or a dict, got {type(config).__name__}")
    return config


def leader_observation_space(config: LeaderEnvConfig) -> spaces.Box:
    """Bounds of the normalised observation: the leader starts in the spawn square and can end at most
    one step (``v_max dt``) outside the region, the target lies in the spawn square, ``theta`` and
    ``psi`` are wrapped to ``[-pi, pi]`` and ``v`` is clamped to ``[0, v_max]``."""
    world, r = config.world, config.robot
    w, h, s, m = world.width, world.height, r.max_speed * world.dt, r.spawn_margin
    dx, dy = (m - w - s, w - m + s), (m - h - s, h - m + s)
    d_max = math.hypot(max(map(abs, dx)), max(map(abs, dy)))
    low = np.array([-s, -s, -math.pi, 0.0, dx[0], dy[0], 0.0, -math.pi])
    high = np.array([w + s, h + s, math.pi, r.max_speed, dx[1], dy[1], d_max, math.pi])
    scale = leader_obs_scale(world, r).double().numpy()
    eps = 1e-5                                                    # float32 rounding of the divisions
    return spaces.Box((low / scale - eps).astype(np.float32), (high / scale + eps).astype(np.float32),
                      dtype=np.float32)


def _step_values(nxt) -> np.ndarray:
    """``[B, 1 + 7 + 2]``: reward, the reward terms, reached, outside (one device-to-host copy)."""
    terms = nxt.get("reward_terms")
    reached = nxt.get("reached").float()
    outside = (nxt.get("terminated") & ~nxt.get("reached")).float()
    cols = [nxt.get("reward")] + [terms.get(k) for k in REWARD_TERMS] + [reached, outside]
    return to_numpy(torch.cat(cols, -1))


class LeaderNavEnv(gymnasium.Env):
    """One leader world (``hhypidrl/LeaderNav-v0``); ``config``: a ``LeaderEnvConfig`` or a nested dict.

    ``reset(seed=s)`` seeds the torch env's generator with ``s``, so the episode equals world 0 of
    ``make_leader_env(config, num_envs=1, seed=s)``; without a seed the first reset draws one from
    Gymnasium's ``np_random``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, config: LeaderEnvConfig | dict | None = None, *, render_mode: str | None = None,
                 device=None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.config = leader_config(config)
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": round(1 / self.config.world.dt)}
        self.observation_space = leader_observation_space(self.config)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self.driver = TorchEnvDriver(make_leader_env(self.config, num_envs=1, device=device), "action")
        self._trail: list = []
        self._ended: str | None = None          # "terminated" / "truncated" once the episode is over
        self._renderer = None

    @property
    def torchrl_env(self):
        """The TorchRL env underneath (batch ``[1]``)."""
        return self.driver.env

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        seed = check_seed(seed)
        check_options(options, "LeaderNavEnv")
        super().reset(seed=seed)
        td = self.driver.reset(seed if seed is not None else draw_seed(self.np_random))
        self._ended = None
        self._trail = [to_numpy(td.get("pose")[0, :2])]
        return to_numpy(td.get("observation")[0]), {}

    def step(self, action):
        if self._ended:
            raise ResetNeeded(f"the episode ended ({self._ended}); call reset() before step()")
        state, nxt = self.driver.step(action, single=True)
        v = _step_values(nxt)[0]
        terminated, truncated = (bool(f[0]) for f in self.driver.flags(nxt))
        self._ended = "terminated" if terminated else "truncated" if truncated else None
        info = {"reward_terms": dict(zip(REWARD_TERMS, v[1:8].tolist())),
                "reached": bool(v[8]), "outside": bool(v[9])}
        self._trail.append(to_numpy(state.get("pose")[0, :2]))
        return to_numpy(state.get("observation")[0]), float(v[0]), terminated, truncated, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            from .render import ArenaRenderer
            self._renderer = ArenaRenderer(self.config.world, self.config.robot)
        td = self.driver.td
        if td is None:
            raise RuntimeError("call reset() before render()")
        return self._renderer.frame(to_numpy(td.get("pose")[0]), to_numpy(td.get("target")[0]), np.stack(self._trail))

    def close(self):
        self._renderer = None


class LeaderNavVectorEnv(VectorEnv):
    """``num_envs`` leader worlds in one batched torch env (``gymnasium.make_vec("hhypidrl/LeaderNav-v0",
    num_envs=B)``), not ``B`` copies. Next-step autoreset: the step after a world's episode ends returns
    its first observation, reward 0 and no termination (the action is ignored).

    ``reset(seed=s)`` seeds the one generator of the batch with ``s``: the worlds equal those of
    ``make_leader_env(config, num_envs=B, seed=s)``; a list of seeds is not supported.
    ``info`` holds ``reward_terms`` (dict of ``[B]`` arrays), ``reached`` and ``outside`` with
    Gymnasium's ``_key`` masks (all True: every world reports every key).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, config: LeaderEnvConfig | dict | None = None, *, device=None,
                 render_mode: str | None = None, max_episode_steps: int | None = None):
        if render_mode is not None:
            raise ValueError("LeaderNavVectorEnv does not render; use the single env (gymnasium.make) for frames")
        if max_episode_steps is not None:
            raise ValueError("the episode limit is config.world.max_steps, not max_episode_steps")
        self.config = leader_config(config)
        self.num_envs = check_num_envs(num_envs, "LeaderNavVectorEnv")
        self.render_mode = None
        self.single_observation_space = leader_observation_space(self.config)
        self.single_action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.driver = TorchEnvDriver(make_leader_env(self.config, num_envs=self.num_envs, device=device), "action")

    @property
    def torchrl_env(self):
        return self.driver.env

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if isinstance(seed, (list, tuple)) or (isinstance(seed, np.ndarray) and seed.ndim):
            raise ValueError("LeaderNavVectorEnv has one generator for the batch: pass one int seed, not a list")
        seed = check_seed(seed)
        check_options(options, "LeaderNavVectorEnv")
        super().reset(seed=seed)
        td = self.driver.reset(seed if seed is not None else draw_seed(self.np_random))
        return to_numpy(td.get("observation")), {}

    def step(self, actions):
        state, nxt = self.driver.step(actions)
        v = _step_values(nxt)
        fresh = to_numpy(self.driver.fresh)
        v[fresh] = 0.0
        terminated, truncated = (to_numpy(f) for f in self.driver.flags(nxt))
        every = np.ones(self.num_envs, dtype=bool)
        terms = {k: v[:, 1 + i].copy() for i, k in enumerate(REWARD_TERMS)}
        terms.update({f"_{k}": every for k in REWARD_TERMS})
        info = {"reward_terms": terms, "_reward_terms": every, "reached": v[:, 8] > 0, "_reached": every,
                "outside": v[:, 9] > 0, "_outside": every}
        return to_numpy(state.get("observation")), v[:, 0].copy(), terminated, truncated, info
