"""Scripted leader policies (SPEC §10): usable wherever the trained leader is, for tests and calibration."""
from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ..config import LeaderConfig, WorldConfig


class PursuitLeader(TensorDictModuleBase):
    """Simple pursuit: steering target ``2 psi`` clipped to ``phi_max``, speed held at ``cruise_speed``.

    Reads the paper-normalised 8-value ``"observation" [B, 8]`` (``v / v_max`` at index 3,
    ``psi / pi`` at index 7) and writes ``"action" [B, 2]`` in ``[-1, 1]``: the acceleration that
    reaches the speed target as fast as ``a_max`` allows, and the normalised steering target.

    With ``turn_slowdown_floor = f`` the speed target is ``cruise_speed * max(cos psi, f)``: the
    leader slows down while it turns toward its target. ``f = 0.4`` reproduces all of SPEC §10's
    calibration figures (docs/formation.md, "Why our FF+PD error differs"); ``None`` keeps the speed.
    """

    def __init__(self, cruise_speed: float = 2.4, steer_gain: float = 2.0, leader: LeaderConfig | None = None,
                 world: WorldConfig | None = None, in_key="observation", out_key="action",
                 turn_slowdown_floor: float | None = None):
        super().__init__()
        self.leader, self.world = leader or LeaderConfig(), world or WorldConfig()
        if not 0.0 <= cruise_speed <= self.leader.max_speed:
            raise ValueError(f"cruise_speed = {cruise_speed} must lie in [0, max_speed = {self.leader.max_speed}]")
        if turn_slowdown_floor is not None and not 0.0 <= turn_slowdown_floor <= 1.0:
            raise ValueError(f"turn_slowdown_floor = {turn_slowdown_floor} must lie in [0, 1] or be None")
        self.cruise_speed, self.steer_gain, self.floor = cruise_speed, steer_gain, turn_slowdown_floor
        self.in_keys, self.out_keys = [in_key], [out_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.in_keys[0])
        v = obs[..., 3] * self.leader.max_speed
        psi = obs[..., 7] * math.pi
        target = self.cruise_speed if self.floor is None else self.cruise_speed * torch.cos(psi).clamp_min(self.floor)
        accel = ((target - v) / (self.leader.max_accel * self.world.dt)).clamp(-1.0, 1.0)
        steer = (self.steer_gain * psi / self.leader.max_steer).clamp(-1.0, 1.0)
        tensordict.set(self.out_keys[0], torch.stack((accel, steer), -1))
        return tensordict
