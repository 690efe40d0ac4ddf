"""Reference residuals that know the leader's future (what a learned residual could reach; issue 4, issue 12).

:class:`PreviewResidual` knows the leader's next move, :class:`OpenLoopResidual` replays a sequence planned on the
leader's whole path (:func:`hhypidrl.oracle.plan_residual`). Both are TensorDict modules writing
``("followers", "action")`` like the learned residual, beside :class:`hhypidrl.follower_eval.DampingResidual`;
``recipes/tracking_bound.py`` measures them.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from .control import hm_drl_command
from .formations import desired_positions
from .geometry import world_to_local
from .kinematics import yaw_rate


class PreviewResidual(TensorDictModuleBase):
    """A residual that cheats: it runs the env's leader policy and kinematics to know the desired positions
    after this step, ``d_{t+1}``, and asks for ``(d_{t+1} - p_t) / dt`` (deadbeat), i.e. the residual
    ``clip((v* - v_ff+pd) / a_scaling, -1, 1)`` in ``O_L``, on the env's own feed-forward (``control.ff_source``).
    Nominal conditions only (true leader state)."""

    def __init__(self, env):
        super().__init__()
        self.env = env.base_env if hasattr(env, "base_env") else env
        self.in_keys = ["leader_pose", "leader_speed", "leader_steer", "leader_omega", "leader_alpha",
                        "leader_observation", ("followers", "position"), ("followers", "error"),
                        ("followers", "error_rate")]
        self.out_keys = [("followers", "action")]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        cfg = self.env.config
        dt = cfg.world.dt
        pose, v, phi = td.get("leader_pose"), td.get("leader_speed")[:, 0], td.get("leader_steer")[:, 0]
        x, y, th, v1, phi1 = self.env.leader_move(pose, v, phi, self.env.leader_action(td.get("leader_observation"),
                                                                                      phi))
        d_next = desired_positions(torch.stack((x, y), -1), th, self.env.offsets)
        f = td.get("followers")
        v_star = world_to_local((d_next - f.get("position")) / dt, pose[:, 2].unsqueeze(-1))
        base = hm_drl_command(error=f.get("error"), error_rate=f.get("error_rate"), leader_theta=pose[:, 2],
                              leader_v=v, omega=td.get("leader_omega")[:, 0], alpha=td.get("leader_alpha")[:, 0],
                              offsets=self.env.offsets, action=torch.zeros_like(v_star), dt=dt,
                              control=cfg.control.replace(use_rl=False), follower=cfg.follower, leader_v_next=v1,
                              omega_next=yaw_rate(v1, phi1, cfg.leader.wheelbase))["v_local"]
        td.set(self.out_keys[0], ((v_star - base) / cfg.control.a_scaling).clamp(-1.0, 1.0))
        return td


class OpenLoopResidual(TensorDictModuleBase):
    """Replays a fixed action sequence ``[E, T, N, 2]``: world ``i`` at step ``k`` gets ``actions[i, k]``."""

    def __init__(self, actions: torch.Tensor):
        super().__init__()
        self.actions = actions.float()
        self.in_keys, self.out_keys = ["step_count"], [("followers", "action")]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        k = td.get("step_count").view(-1).clamp(max=self.actions.shape[1] - 1)
        td.set(self.out_keys[0], self.actions[torch.arange(k.numel()), k])
        return td
