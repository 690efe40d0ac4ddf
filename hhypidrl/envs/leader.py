"""Batched Ackermann-leader navigation environment (SPEC §1, §2; paper §IV-A).

The robot state lives in the tensordict (keys below), so rollouts, partial resets and replay all
carry it for free; only the random generator lives on ``self``. ``_step`` is a thin wrapper over
the pure functions in :mod:`hhypidrl.kinematics`, :mod:`hhypidrl.observations` and
:mod:`hhypidrl.rewards`.

Keys (``B`` worlds):
  ``observation [B, 8]``   raw ``[x, y, theta, v, dx, dy, D, psi]`` (normalise with
                           :class:`hhypidrl.transforms.LeaderObservationNorm`)
  ``pose [B, 3]``          ``(x, y, theta)`` in the world frame
  ``speed [B, 1]``, ``steer [B, 1]``  ``v`` [m/s] and steering angle ``phi`` [rad]
  ``target [B, 2]``        target position
  ``step_count [B, 1]``    steps since reset (int64)
  ``reached [B, 1]``       target reached on this step (bool)
  ``("reward_terms", k) [B, 1]``  each reward term: dist, align, speed, steer, time, reach, boundary
  ``action [B, 2]``        ``[a, delta]`` in ``[-1, 1]``: acceleration and steering target, normalised
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from ..config import LeaderEnvConfig
from ..geometry import outside_world
from ..kinematics import ackermann_step
from ..observations import leader_raw_observation
from ..rewards import leader_reward_terms
from ..spawn import sample_start_and_target
from ._reset_merge import RowResetMerge
from ._tensordict import fast_tensordict

REWARD_TERMS = ("dist", "align", "speed", "steer", "time", "reach", "boundary")


class AckermannNavEnv(RowResetMerge, EnvBase):
    """``B`` independent leader worlds stepped as tensors: drive to a random target."""

    batch_locked = True

    def __init__(self, config: LeaderEnvConfig | None = None, *, batch_size=(1,), device=None, seed: int | None = None):
        batch_size = torch.Size(batch_size if not isinstance(batch_size, int) else [batch_size])
        if len(batch_size) != 1 or batch_size[0] < 1:
            raise ValueError(f"AckermannNavEnv needs batch_size=[B] with B >= 1, got {list(batch_size)}")
        super().__init__(device=device, batch_size=batch_size)
        self.config = config if config is not None else LeaderEnvConfig()
        if not isinstance(self.config, LeaderEnvConfig):
            raise TypeError(f"config must be a LeaderEnvConfig, got {type(self.config).__name__}")
        self.rng = torch.Generator()
        self._make_specs()
        self.set_seed(0 if seed is None else seed)

    def _make_specs(self) -> None:
        bs = self.batch_size
        flt = lambda n: Unbounded(shape=(*bs, n), dtype=torch.float32, device=self.device)  # noqa: E731
        flag = lambda: Categorical(2, shape=(*bs, 1), dtype=torch.bool, device=self.device)  # noqa: E731
        self.observation_spec = Composite(
            observation=flt(8), pose=flt(3), speed=flt(1), steer=flt(1), target=flt(2),
            step_count=Unbounded(shape=(*bs, 1), dtype=torch.int64, device=self.device),
            reached=flag(),
            reward_terms=Composite({k: flt(1) for k in REWARD_TERMS}, shape=bs, device=self.device),
            shape=bs, device=self.device)
        self.action_spec = Bounded(low=-1.0, high=1.0, shape=(*bs, 2), device=self.device)
        self.reward_spec = Unbounded(shape=(*bs, 1), device=self.device)
        self.done_spec = Composite(done=flag(), terminated=flag(), truncated=flag(), shape=bs, device=self.device)

    def _set_seed(self, seed: int | None) -> None:
        self.rng.manual_seed(0 if seed is None else int(seed))

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        B = self.batch_size[0]
        mask = None if tensordict is None else tensordict.get("_reset", None)
        rows = torch.arange(B) if mask is None else mask.view(-1).nonzero().view(-1).cpu()
        start, target, heading = sample_start_and_target(rows.numel(), self.config.world, self.config.robot, self.rng)
        pose = torch.zeros(B, 3)
        goal = torch.zeros(B, 2)
        pose[rows, :2], pose[rows, 2], goal[rows] = start, heading, target
        pose, goal = pose.to(self.device), goal.to(self.device)
        zeros = torch.zeros(B, 1, device=self.device)
        no = torch.zeros(B, 1, dtype=torch.bool, device=self.device)
        obs = leader_raw_observation(pose[:, 0], pose[:, 1], pose[:, 2], zeros[:, 0], goal)
        return fast_tensordict({
            "observation": obs, "pose": pose, "speed": zeros, "steer": zeros.clone(), "target": goal,
            "step_count": torch.zeros(B, 1, dtype=torch.int64, device=self.device), "reached": no,
            "reward_terms": {k: zeros.clone() for k in REWARD_TERMS},
            "done": no.clone(), "terminated": no.clone(), "truncated": no.clone()}, self.batch_size, self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        cfg, world, robot = self.config, self.config.world, self.config.robot
        pose, target = tensordict.get("pose"), tensordict.get("target")
        v, phi = tensordict.get("speed")[:, 0], tensordict.get("steer")[:, 0]
        action = tensordict.get("action")
        x0, y0, th0 = pose.unbind(-1)
        x, y, th, v1, phi1 = ackermann_step(
            x0, y0, th0, v, phi, action[:, 0], action[:, 1], dt=world.dt, wheelbase=robot.wheelbase,
            max_speed=robot.max_speed, max_accel=robot.max_accel, max_steer=robot.max_steer,
            max_steer_rate=robot.max_steer_rate)
        obs = leader_raw_observation(x, y, th, v1, target)
        dist, psi = obs[:, 6], obs[:, 7]
        dist_prev = psi_prev = None
        if cfg.reward.mode != "paper":
            prev = leader_raw_observation(x0, y0, th0, v, target)
            dist_prev, psi_prev = prev[:, 6], prev[:, 7]
        reached = dist < robot.target_radius
        out = outside_world(x, y, world.width, world.height)
        terms = leader_reward_terms(dist=dist, psi=psi, v=v1, phi=phi1, phi_prev=phi, dist_prev=dist_prev,
                                    psi_prev=psi_prev, reached=reached, out_of_bounds=out,
                                    cfg=cfg.reward, robot=robot)
        reward = torch.stack(tuple(terms.values()), 0).sum(0)
        steps = tensordict.get("step_count") + 1
        terminated = (reached | out).unsqueeze(-1)
        truncated = (steps >= world.max_steps) & ~terminated
        return fast_tensordict({
            "observation": obs, "pose": torch.stack((x, y, th), -1), "speed": v1.unsqueeze(-1),
            "steer": phi1.unsqueeze(-1), "target": target, "step_count": steps, "reached": reached.unsqueeze(-1),
            "reward_terms": {k: t.unsqueeze(-1) for k, t in terms.items()}, "reward": reward.unsqueeze(-1),
            "done": terminated | truncated, "terminated": terminated, "truncated": truncated},
            self.batch_size, self.device)
