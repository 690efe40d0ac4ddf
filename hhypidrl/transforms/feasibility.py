"""Leader transforms of the formation-feasibility limit (issue 12): the limit on the action, and the
optional observation of the feasible steering interval. Thin wrappers over :mod:`hhypidrl.feasibility`.

Both read the leader's speed and steering angle (``"speed"``, ``"steer"`` ``[B, 1]`` in
:class:`hhypidrl.envs.AckermannNavEnv`); :class:`hhypidrl.envs.FormationEnv` calls
:meth:`LeaderFeasibility.limit` on its internal leader, so the limit is the same in both envs.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Unbounded
from torchrl.envs.transforms import Transform

from ..config import FeasibilityConfig, LeaderConfig, WorldConfig
from ..accel_feasibility import accel_limit_features, limit_leader_accel
from ..feasibility import limit_features, limit_leader_action


def _offsets(feasibility: FeasibilityConfig, offsets: torch.Tensor | None) -> torch.Tensor:
    if offsets is not None:
        return torch.as_tensor(offsets, dtype=torch.float32)
    from ..formations import formation_offsets
    return formation_offsets(feasibility.formation)


class LeaderFeasibility(Transform):
    """On the way in (``inv``), replace the leader's ``action`` by :func:`limit_leader_action` of it: after the
    step every slot of ``feasibility.formation`` moves at most ``kappa v_f,max``.

    The tensordict the collector keeps holds the policy's own action; the env runs the limited one, so the
    limit is part of the environment the policy learns in. ``offsets [N, 2]`` overrides the formation's.
    """

    def __init__(self, feasibility: FeasibilityConfig, robot: LeaderConfig | None = None,
                 world: WorldConfig | None = None, *, offsets: torch.Tensor | None = None, action_key="action",
                 speed_key="speed", steer_key="steer"):
        super().__init__(in_keys=[], out_keys=[])
        self.feasibility, self.robot = feasibility, robot or LeaderConfig()
        self.dt = (world or WorldConfig()).dt
        self.action_key, self.speed_key, self.steer_key = action_key, speed_key, steer_key
        self.register_buffer("offsets", _offsets(feasibility, offsets))

    def limit(self, action: torch.Tensor, v: torch.Tensor, phi: torch.Tensor,
              offsets: torch.Tensor | None = None) -> torch.Tensor:
        """The limited action ``[B, 2]`` for ``action [B, 2]`` at speed and steering angle ``[B]``: the speed limit,
        then (``feasibility.accel_enabled``) the acceleration limit of :func:`limit_leader_accel`. ``offsets
        [B, N, 2]``, where given, are used instead of the registered buffer (a formation per world)."""
        f, offsets = self.feasibility, (self.offsets if offsets is None else offsets).to(action)
        action = limit_leader_action(action, v, phi, offsets, max_slot_speed=f.max_slot_speed,
                                     robot=self.robot, dt=self.dt, gives_way=f.gives_way)
        if f.accel_enabled:
            action = limit_leader_accel(action, v, phi, offsets, max_change=f.max_slot_accel * self.dt,
                                        robot=self.robot, dt=self.dt, hold_share=f.accel_hold_share,
                                        max_slot_speed=f.max_slot_speed, axis_fallback=f.accel_axis_fallback)
        return action

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        v, phi = tensordict.get(self.speed_key)[..., 0], tensordict.get(self.steer_key)[..., 0]
        tensordict.set(self.action_key, self.limit(tensordict.get(self.action_key), v, phi))
        return tensordict


class FeasibilityObservation(Transform):
    """Append :func:`limit_features` ``[phi, phi_lo, phi_hi] / phi_max`` to ``observation`` (``[B, 8]`` ->
    ``[B, 11]``): the steering angle, which the paper's observation lacks and which bounds the next
    angles, and the steering interval feasible at the current speed (a function of the speed alone, so it
    only saves the policy learning it). With the acceleration limit (``feasibility.accel_enabled``) also
    :func:`accel_limit_features`, the room the limit leaves the next steering angle and speed (``[B, 15]``)."""

    def __init__(self, feasibility: FeasibilityConfig, robot: LeaderConfig | None = None,
                 world: WorldConfig | None = None, *, offsets: torch.Tensor | None = None,
                 observation_key="observation", speed_key="speed", steer_key="steer"):
        super().__init__(in_keys=[observation_key, speed_key, steer_key], out_keys=[observation_key])
        self.feasibility, self.robot = feasibility, robot or LeaderConfig()
        self.dt = (world or WorldConfig()).dt
        self.register_buffer("offsets", _offsets(feasibility, offsets))

    def features(self, v: torch.Tensor, phi: torch.Tensor, offsets: torch.Tensor | None = None) -> torch.Tensor:
        """``[B, feasibility.n_features]`` for speed and steering angle ``[B]``. ``offsets [B, N, 2]``, where given,
        are used instead of the registered buffer (a formation per world)."""
        f, offsets = self.feasibility, (self.offsets if offsets is None else offsets).to(v)
        out = limit_features(v, phi, offsets, f.max_slot_speed, self.robot)
        if f.accel_enabled:
            room = accel_limit_features(v, phi, offsets, max_change=f.max_slot_accel * self.dt, robot=self.robot,
                                        dt=self.dt, hold_share=f.accel_hold_share, max_slot_speed=f.max_slot_speed)
            out = torch.cat((out, room), -1)
        return out

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        obs, v, phi = (next_tensordict.get(k) for k in self.in_keys)
        next_tensordict.set(self.out_keys[0], torch.cat((obs, self.features(v[..., 0], phi[..., 0])), -1))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        src = observation_spec[self.in_keys[0]]
        observation_spec[self.out_keys[0]] = Unbounded(shape=(*src.shape[:-1], src.shape[-1] + self.feasibility.n_features),
                                                       dtype=src.dtype, device=src.device)
        return observation_spec
