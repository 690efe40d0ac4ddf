"""``hhypidrl/Formation-v0``: the followers' residual task as one centralised agent, the trained leader inside.

Both envs drive :func:`hhypidrl.envs.make_formation_env`: the observation ``[N, 12 + 4(N-1)]`` (``[3, 20]``
for the triangle) is the SPEC §6 follower observation the project's follower learners see, the action
``[N, 2]`` in ``[-1, 1]`` is every follower's residual (``v_rl = a_scaling * action``, in the leader
frame, added to the feed-forward and PD parts the controller choice keeps). The reward is the sum of
the followers' rewards (``info["follower_rewards"]`` has each); ``terminated``: the leader reached its
target or left the region, or robots collided; ``truncated``: the episode limit.

Configuration through ``gymnasium.make`` keyword arguments (:func:`formation_config`, :func:`make_leader`):
``config`` (a ``FormationEnvConfig`` or nested dict), ``formation``, ``controller``, ``disturbance``,
``leader``, ``leader_checkpoint``, ``device``. Actions (exactly ``(N, 2)``, ``(B, N, 2)`` batched, finite), seeds,
``reset(options)``, ``num_envs`` and the order of calls are checked as in :mod:`hhypidrl.gym.leader`.
"""
from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..config import FormationConfig, FormationEnvConfig
from ..config.disturbance import disturbance_preset
from ..envs.factory import make_formation_env
from ..envs.formation import FOLLOWER_REWARD_TERMS, GROUP
from ..follower_eval import controller_config
from ._driver import (ResetNeeded, TorchEnvDriver, check_num_envs, check_options, check_seed, draw_seed,
                      to_numpy)

#: the residual tasks (the learned cases of paper Table 7, recipes/ablation.py): the parts of the
#: law the residual is added to; ``rl`` alone gets the followers' full speed as its scale, as in the ablation
CONTROLLERS = ("ff+pd+rl", "pd+rl", "ff+rl", "rl")
ACTION_KEY = (GROUP, "action")


def formation_config(config: FormationEnvConfig | dict | None = None, *, formation: str | None = None,
                     controller: str | None = None, disturbance: str | None = None) -> FormationEnvConfig:
    """``config`` (default: the paper's triangle with FF + PD + RL, nominal) with the named shortcuts applied:
    ``formation`` a named formation, ``controller`` one of :data:`CONTROLLERS`, ``disturbance`` a preset
    (``nominal``, ``disturbed``). Bad names raise ``ConfigError`` / ``ValueError``."""
    if config is None:
        cfg = FormationEnvConfig()
    elif isinstance(config, dict):
        cfg = FormationEnvConfig.from_dict(config)
    elif isinstance(config, FormationEnvConfig):
        cfg = config
    else:
        raise TypeError(f"config must be a FormationEnvConfig or a dict, got {type(config).__name__}")
    if formation is not None:
        cfg = cfg.replace(formation=FormationConfig(name=formation, spacing=cfg.formation.spacing,
                                                    r_norm=cfg.formation.r_norm))
    if controller is not None:
        if controller not in CONTROLLERS:
            raise ValueError(f"unknown controller {controller!r}; known: {CONTROLLERS}")
        if controller == "rl":
            control = cfg.control.replace(use_ff=False, use_pd=False, use_rl=True, a_scaling=cfg.follower.max_speed)
        else:
            control = controller_config({"ff+pd+rl": "hm-drl", "pd+rl": "pd", "ff+rl": "ff"}[controller],
                                        cfg.control).replace(use_rl=True)
        cfg = cfg.replace(control=control)
    if disturbance is not None:
        cfg = cfg.replace(disturbance=disturbance_preset(disturbance))
    if not cfg.control.use_rl:
        raise ValueError("Formation-v0's action is the residual: config.control.use_rl must be True")
    return cfg


def make_leader(leader: str = "shipped", leader_checkpoint=None, device=None):
    """The leader policy inside the env: ``shipped`` (trained), ``pursuit`` or ``pursuit-slow`` (scripted)."""
    from ..agents.leader import make_leader_policy
    return make_leader_policy(leader, leader_checkpoint, device)


def _build(num_envs, config, formation, controller, disturbance, leader, leader_checkpoint, device):
    cfg = formation_config(config, formation=formation, controller=controller, disturbance=disturbance)
    env = make_formation_env(cfg, num_envs=num_envs, device=device,
                             leader_policy=make_leader(leader, leader_checkpoint, device))
    n, dim = env.base_env.n_followers, env.base_env.obs_dim
    obs = spaces.Box(-np.inf, np.inf, (n, dim), dtype=np.float32)
    act = spaces.Box(-1.0, 1.0, (n, 2), dtype=np.float32)
    return cfg, TorchEnvDriver(env, ACTION_KEY), obs, act


def step_info(nxt) -> dict[str, np.ndarray]:
    """Batched ``[B, ...]`` info arrays of one step: per-follower rewards, reward terms, position and
    spacing errors ``[B, N]``, and the ``reached`` / ``collision`` / ``outside`` flags ``[B]``."""
    f = nxt.get(GROUP)
    reached, collision = nxt.get("reached").view(-1), nxt.get("collision").view(-1)
    outside = nxt.get("terminated").view(-1) & ~reached & ~collision
    return {"follower_rewards": to_numpy(f.get("reward")[..., 0]),
            "reward_terms": {k: to_numpy(f.get(("reward_terms", k))[..., 0]) for k in FOLLOWER_REWARD_TERMS},
            "position_error": to_numpy(f.get("position_error")[..., 0]),
            "spacing_error": to_numpy(f.get("spacing_error")[..., 0]),
            "reached": to_numpy(reached), "collision": to_numpy(collision), "outside": to_numpy(outside)}


class FormationGymEnv(gymnasium.Env):
    """One formation world (``hhypidrl/Formation-v0``). ``reset(seed=s)`` seeds the torch env's
    generator (the episode equals world 0 of ``make_formation_env(config, num_envs=1, seed=s)``)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, config: FormationEnvConfig | dict | None = None, *, formation: str | None = None,
                 controller: str | None = None, disturbance: str | None = None, leader: str = "shipped",
                 leader_checkpoint=None, render_mode: str | None = None, device=None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.config, self.driver, self.observation_space, self.action_space = _build(
            1, config, formation, controller, disturbance, leader, leader_checkpoint, device)
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": round(1 / self.config.world.dt)}
        self.n_followers = self.observation_space.shape[0]
        self._trail: list = []
        self._ended: str | None = None          # "terminated" / "truncated" once the episode is over
        self._renderer = None

    @property
    def torchrl_env(self):
        """The TorchRL env underneath (batch ``[1]``)."""
        return self.driver.env

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        seed = check_seed(seed)
        check_options(options, "FormationGymEnv")
        super().reset(seed=seed)
        td = self.driver.reset(seed if seed is not None else draw_seed(self.np_random))
        self._ended = None
        self._trail = [to_numpy(td.get("leader_pose")[0, :2])]
        return to_numpy(td.get((GROUP, "observation"))[0]), {}

    def step(self, action):
        if self._ended:
            raise ResetNeeded(f"the episode ended ({self._ended}); call reset() before step()")
        state, nxt = self.driver.step(action, single=True)
        terminated, truncated = (bool(f[0]) for f in self.driver.flags(nxt))
        self._ended = "terminated" if terminated else "truncated" if truncated else None
        batched = step_info(nxt)
        info = {k: ({t: a[0] for t, a in v.items()} if isinstance(v, dict) else
                    (bool(v[0]) if v.dtype == bool else v[0])) for k, v in batched.items()}
        self._trail.append(to_numpy(state.get("leader_pose")[0, :2]))
        reward = float(info["follower_rewards"].sum())
        return to_numpy(state.get((GROUP, "observation"))[0]), reward, terminated, truncated, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        td = self.driver.td
        if td is None:
            raise RuntimeError("call reset() before render()")
        if self._renderer is None:
            from .render import ArenaRenderer
            self._renderer = ArenaRenderer(self.config.world, self.config.leader, n_followers=self.n_followers,
                                           follower_radius=self.config.follower.radius)
        return self._renderer.frame(to_numpy(td.get("leader_pose")[0]), to_numpy(td.get("leader_target")[0]),
                                    np.stack(self._trail), to_numpy(td.get((GROUP, "position"))[0]),
                                    to_numpy(td.get((GROUP, "desired_position"))[0]))

    def close(self):
        self._renderer = None


class FormationVectorEnv(VectorEnv):
    """``num_envs`` formation worlds in one batched torch env (``gymnasium.make_vec("hhypidrl/Formation-v0",
    num_envs=B, ...)``), next-step autoreset as :class:`~hhypidrl.gym.leader.LeaderNavVectorEnv`; one int
    seed seeds the batch's generator."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, config: FormationEnvConfig | dict | None = None, *,
                 formation: str | None = None, controller: str | None = None, disturbance: str | None = None,
                 leader: str = "shipped", leader_checkpoint=None, device=None, render_mode: str | None = None,
                 max_episode_steps: int | None = None):
        if render_mode is not None:
            raise ValueError("FormationVectorEnv does not render; use the single env (gymnasium.make) for frames")
        if max_episode_steps is not None:
            raise ValueError("the episode limit is config.world.max_steps, not max_episode_steps")
        self.num_envs = check_num_envs(num_envs, "FormationVectorEnv")
        self.config, self.driver, self.single_observation_space, self.single_action_space = _build(
            self.num_envs, config, formation, controller, disturbance, leader, leader_checkpoint, device)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None

    @property
    def torchrl_env(self):
        return self.driver.env

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if isinstance(seed, (list, tuple)) or (isinstance(seed, np.ndarray) and seed.ndim):
            raise ValueError("FormationVectorEnv has one generator for the batch: pass one int seed, not a list")
        seed = check_seed(seed)
        check_options(options, "FormationVectorEnv")
        super().reset(seed=seed)
        td = self.driver.reset(seed if seed is not None else draw_seed(self.np_random))
        return to_numpy(td.get((GROUP, "observation"))), {}

    def step(self, actions):
        state, nxt = self.driver.step(actions)
        fresh = to_numpy(self.driver.fresh)
        terminated, truncated = (to_numpy(f) for f in self.driver.flags(nxt))
        info = step_info(nxt)
        for arr in (info["follower_rewards"], *info["reward_terms"].values()):
            arr[fresh] = 0.0
        for key in ("reached", "collision", "outside"):
            info[key] = info[key] & ~fresh
        every = np.ones(self.num_envs, dtype=bool)
        info["reward_terms"].update({f"_{k}": every for k in FOLLOWER_REWARD_TERMS})
        info.update({f"_{k}": every for k in list(info)})
        return (to_numpy(state.get((GROUP, "observation"))), info["follower_rewards"].sum(-1), terminated,
                truncated, info)
