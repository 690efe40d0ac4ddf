"""Batched leader-follower formation environment (SPEC §3-§7; paper §IV-B).

One Ackermann leader, driven by a frozen policy module, and ``N`` omnidirectional followers
commanded by the HM-DRL law ``v = v_ff + v_pd + v_rl`` whose residual ``v_rl`` is the agents'
action. Stepping is synchronous (SPEC §5): the leader's action and every follower's command are
computed from the state at ``t``, then all robots move to ``t+1``. The state lives in the
tensordict; only the random generator and the leader policy live on ``self``.

Keys (``B`` worlds, ``N`` followers; ``followers`` has batch size ``[B, N]``):
  ``leader_pose [B, 3]`` ``(x, y, theta)``; ``leader_speed``, ``leader_steer [B, 1]``; ``leader_target [B, 2]``
  ``leader_omega``, ``leader_alpha``, ``leader_accel [B, 1]``  ``omega_t, alpha_t, dv/dt`` (zero at reset)
  ``leader_observation [B, 8]``  the leader's raw observation (normalised before it meets the policy)
  ``step_count [B, 1]``; ``reached``, ``collision [B, 1]`` bool, set on the step they happen
  ``("followers", k)``:
    ``position``, ``velocity``, ``desired_position [B, N, 2]``  world frame (velocity: last command)
    ``error [B, N, 2]``         ``e_t = P_offset - P_actual`` in ``O_L``
    ``error_rate [B, N, 2]``    PD derivative estimate (the controller's memory)
    ``rel_velocity [B, N, 2]``  follower minus leader velocity in ``O_L``
    ``leader_state [B, N, 4]``  ``[v, omega, a_long, a_lat]`` (the same for every follower)
    ``peers [B, N, 4(N-1)]``    ``[dx, dy, dvx, dvy]`` to each other follower in index order, world frame
    ``position_error``, ``spacing_error [B, N, 1]``  SPEC §8 errors
    ``action [B, N, 2]``        residual in ``[-1, 1]^2`` (``O_L``); ``reward [B, N, 1]``
    ``("reward_terms", k) [B, N, 1]`` for k in pos, spacing, holding, progress, proximity, terminal
    ``done``, ``terminated``, ``truncated [B, N, 1]`` (copies of the root flags)
"""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from ..config import FormationEnvConfig
from ..control import (error_rate, hm_drl_command, leader_angular_acceleration, leader_angular_velocity,
                       position_error_local)
from ..formations import (collisions, desired_positions, formation_offsets, pairwise_distances,
                          sample_follower_positions)
from ..geometry import world_to_local
from ..kinematics import ackermann_step, omni_step
from ..metrics import position_errors, spacing_errors
from ..observations import leader_raw_observation, normalize_leader_observation
from ..rewards import follower_reward_terms
from ..spawn import sample_start_and_target

FOLLOWER_REWARD_TERMS = ("pos", "spacing", "holding", "progress", "proximity", "terminal")
GROUP = "followers"


def _default_leader_policy(device):
    from ..agents.leader import load_leader_policy
    return load_leader_policy(path=None, device=device)


class FormationEnv(EnvBase):
    """``B`` independent leader-follower worlds stepped as tensors.

    ``leader_policy`` maps a TensorDict (batch ``[B]``) holding the normalised 8-value
    ``"observation"`` to ``"action" [B, 2]`` in ``[-1, 1]``; by default the shipped trained leader
    (``hhypidrl.agents.leader.load_leader_policy``).
    """

    batch_locked = True

    def __init__(self, config: FormationEnvConfig | None = None, *, batch_size=(1,), device=None,
                 seed: int | None = None, leader_policy: TensorDictModuleBase | None = None):
        batch_size = torch.Size(batch_size if not isinstance(batch_size, int) else [batch_size])
        if len(batch_size) != 1 or batch_size[0] < 1:
            raise ValueError(f"FormationEnv needs batch_size=[B] with B >= 1, got {list(batch_size)}")
        super().__init__(device=device, batch_size=batch_size)
        self.config = config if config is not None else FormationEnvConfig()
        if not isinstance(self.config, FormationEnvConfig):
            raise TypeError(f"config must be a FormationEnvConfig, got {type(self.config).__name__}")
        offsets = formation_offsets(self.config.formation, self.config.follower).to(self.device)
        self.offsets = offsets
        self.n_followers = int(offsets.shape[0])
        self._make_peer_index(self.n_followers)
        self.leader_policy = leader_policy if leader_policy is not None else _default_leader_policy(self.device)
        self.rng = torch.Generator()
        self._make_specs()
        self.set_seed(0 if seed is None else seed)

    def _make_peer_index(self, n: int) -> None:
        """``peer_index [N, N-1]``: the other followers of each follower, in index order."""
        full = torch.arange(n).expand(n, n)
        keep = ~torch.eye(n, dtype=torch.bool)
        self.peer_index = full[keep].view(n, n - 1).to(self.device)

    @property
    def obs_dim(self) -> int:
        """Length of the follower observation built by the transforms: ``12 + 4(N-1)``."""
        return 12 + 4 * (self.n_followers - 1)

    def _make_specs(self) -> None:
        bs, n = self.batch_size, self.n_followers
        na = (*bs, n)
        dev = self.device
        flt = lambda *s: Unbounded(shape=s, dtype=torch.float32, device=dev)  # noqa: E731
        flag = lambda *s: Categorical(2, shape=s, dtype=torch.bool, device=dev)  # noqa: E731
        followers = Composite(
            position=flt(*na, 2), velocity=flt(*na, 2), desired_position=flt(*na, 2), error=flt(*na, 2),
            error_rate=flt(*na, 2), rel_velocity=flt(*na, 2), leader_state=flt(*na, 4),
            peers=flt(*na, 4 * (n - 1)), position_error=flt(*na, 1), spacing_error=flt(*na, 1),
            reward_terms=Composite({k: flt(*na, 1) for k in FOLLOWER_REWARD_TERMS}, shape=na, device=dev),
            shape=na, device=dev)
        self.full_observation_spec = Composite(
            leader_pose=flt(*bs, 3), leader_speed=flt(*bs, 1), leader_steer=flt(*bs, 1), leader_target=flt(*bs, 2),
            leader_omega=flt(*bs, 1), leader_alpha=flt(*bs, 1), leader_accel=flt(*bs, 1),
            leader_observation=flt(*bs, 8),
            step_count=Unbounded(shape=(*bs, 1), dtype=torch.int64, device=dev),
            reached=flag(*bs, 1), collision=flag(*bs, 1),
            followers=followers, shape=bs, device=dev)
        self.full_action_spec = Composite(
            followers=Composite(action=Bounded(low=-1.0, high=1.0, shape=(*na, 2), device=dev), shape=na, device=dev),
            shape=bs, device=dev)
        self.full_reward_spec = Composite(
            followers=Composite(reward=flt(*na, 1), shape=na, device=dev), shape=bs, device=dev)
        self.full_done_spec = Composite(
            done=flag(*bs, 1), terminated=flag(*bs, 1), truncated=flag(*bs, 1),
            followers=Composite(done=flag(*na, 1), terminated=flag(*na, 1), truncated=flag(*na, 1),
                                shape=na, device=dev),
            shape=bs, device=dev)

    def _set_seed(self, seed: int | None) -> None:
        self.rng.manual_seed(0 if seed is None else int(seed))

    def _follower_features(self, p: torch.Tensor, vel: torch.Tensor, pose: torch.Tensor, v: torch.Tensor,
                           omega: torch.Tensor, accel: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per-follower raw features at one state; tensors as in the module docstring."""
        n = self.n_followers
        p_d = desired_positions(pose[:, :2], pose[:, 2], self.offsets)
        e = position_error_local(p, p_d, pose[:, 2])
        lead_vel = torch.stack((v, torch.zeros_like(v)), -1).unsqueeze(-2)
        rel_vel = world_to_local(vel, pose[:, 2].unsqueeze(-1)) - lead_vel
        lead = torch.stack((v, omega, accel, v * omega), -1).unsqueeze(-2).expand(-1, n, 4)
        d_p = p[:, self.peer_index] - p.unsqueeze(-2)
        d_v = vel[:, self.peer_index] - vel.unsqueeze(-2)
        peers = torch.cat((d_p, d_v), -1).flatten(-2)
        return {"desired_position": p_d, "error": e, "rel_velocity": rel_vel, "leader_state": lead.contiguous(),
                "peers": peers, "position_error": position_errors(p, p_d).unsqueeze(-1),
                "spacing_error": spacing_errors(p, self.offsets).unsqueeze(-1)}

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        cfg = self.config
        B, n, dev = self.batch_size[0], self.n_followers, self.device
        mask = None if tensordict is None else tensordict.get("_reset", None)
        rows = torch.arange(B) if mask is None else mask.view(-1).nonzero().view(-1).cpu()
        start, target, heading = sample_start_and_target(rows.numel(), cfg.world, cfg.leader, self.rng)
        pose, goal = torch.zeros(B, 3), torch.zeros(B, 2)
        pose[rows, :2], pose[rows, 2], goal[rows] = start, heading, target
        p_d = desired_positions(pose[:, :2], pose[:, 2], self.offsets.cpu())
        p = p_d.clone()
        p[rows] = sample_follower_positions(p_d[rows], pose[rows, :2], cfg.follower, self.rng, cfg.spawn_tries)
        pose, goal, p = pose.to(dev), goal.to(dev), p.to(dev)
        zeros = torch.zeros(B, device=dev)
        vel = torch.zeros(B, n, 2, device=dev)
        feats = self._follower_features(p, vel, pose, zeros, zeros, zeros)
        z1 = zeros.unsqueeze(-1)
        no = torch.zeros(B, 1, dtype=torch.bool, device=dev)
        no_n = torch.zeros(B, n, 1, dtype=torch.bool, device=dev)
        followers = TensorDict(
            position=p, velocity=vel, error_rate=torch.zeros_like(vel), **feats,
            reward_terms=TensorDict({k: torch.zeros(B, n, 1, device=dev) for k in FOLLOWER_REWARD_TERMS},
                                    batch_size=[B, n]),
            done=no_n, terminated=no_n.clone(), truncated=no_n.clone(), batch_size=[B, n], device=dev)
        return TensorDict(
            leader_pose=pose, leader_speed=z1, leader_steer=z1.clone(), leader_target=goal,
            leader_omega=z1.clone(), leader_alpha=z1.clone(), leader_accel=z1.clone(),
            leader_observation=leader_raw_observation(pose[:, 0], pose[:, 1], pose[:, 2], zeros, goal),
            step_count=torch.zeros(B, 1, dtype=torch.int64, device=dev), reached=no, collision=no.clone(),
            followers=followers, done=no.clone(), terminated=no.clone(), truncated=no.clone(),
            batch_size=self.batch_size, device=dev)

    def leader_action(self, leader_observation: torch.Tensor) -> torch.Tensor:
        """Run the leader policy on the normalised observation ``[B, 8]`` -> action ``[B, 2]``."""
        cfg = self.config
        obs = normalize_leader_observation(leader_observation, cfg.world, cfg.leader)
        mode = ExplorationType.DETERMINISTIC if cfg.leader_deterministic else ExplorationType.RANDOM
        with torch.no_grad(), set_exploration_type(mode):
            out = self.leader_policy(TensorDict(observation=obs, batch_size=self.batch_size, device=self.device))
        return out.get("action").clamp(-1.0, 1.0)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        cfg, world, lead, fol = self.config, self.config.world, self.config.leader, self.config.follower
        dt, n = world.dt, self.n_followers
        pose, target = tensordict.get("leader_pose"), tensordict.get("leader_target")
        v, phi = tensordict.get("leader_speed")[:, 0], tensordict.get("leader_steer")[:, 0]
        omega, alpha = tensordict.get("leader_omega")[:, 0], tensordict.get("leader_alpha")[:, 0]
        f = tensordict.get(GROUP)
        # followers: command from the state at t
        cmd = hm_drl_command(error=f.get("error"), error_rate=f.get("error_rate"), leader_theta=pose[:, 2],
                             leader_v=v, omega=omega, alpha=alpha, offsets=self.offsets, action=f.get("action"),
                             dt=dt, control=cfg.control, follower=fol)
        p = omni_step(f.get("position"), cmd["v_world"], dt)
        # leader: action from the state at t
        a = self.leader_action(tensordict.get("leader_observation"))
        x, y, th, v1, phi1 = ackermann_step(
            pose[:, 0], pose[:, 1], pose[:, 2], v, phi, a[:, 0], a[:, 1], dt=dt, wheelbase=lead.wheelbase,
            max_speed=lead.max_speed, max_accel=lead.max_accel, max_steer=lead.max_steer,
            max_steer_rate=lead.max_steer_rate)
        pose1 = torch.stack((x, y, th), -1)
        omega1 = leader_angular_velocity(th, pose[:, 2], dt)
        alpha1 = leader_angular_acceleration(omega1, omega, dt)
        accel1 = (v1 - v) / dt
        feats = self._follower_features(p, cmd["v_world"], pose1, v1, omega1, accel1)
        rate1 = error_rate(feats["error"], f.get("error"), f.get("error_rate"), dt, cfg.control)
        # events and rewards at t+1
        lobs = leader_raw_observation(x, y, th, v1, target)
        reached = lobs[:, 6] < lead.target_radius
        outside = (x < 0) | (x > world.width) | (y < 0) | (y > world.height)
        collided = collisions(p, pose1[:, :2], fol)
        e = feats["position_error"][..., 0]
        terms = follower_reward_terms(
            e=e, e_prev=f.get("position_error")[..., 0], e_dist=feats["spacing_error"][..., 0],
            d_leader=(p - pose1[:, None, :2]).norm(dim=-1), d_peers=pairwise_distances(p),
            collided=collided, reached=reached, cfg=cfg.reward)
        reward = torch.stack(tuple(terms.values()), 0).sum(0).unsqueeze(-1)
        steps = tensordict.get("step_count") + 1
        terminated = (reached | outside | collided).unsqueeze(-1)
        truncated = (steps >= world.max_steps) & ~terminated
        done = terminated | truncated
        expand = lambda t: t.unsqueeze(-2).expand(-1, n, 1).clone()  # noqa: E731
        followers = TensorDict(
            position=p, velocity=cmd["v_world"], error_rate=rate1, **feats,
            reward_terms=TensorDict({k: t.unsqueeze(-1) for k, t in terms.items()}, batch_size=[*self.batch_size, n]),
            reward=reward, done=expand(done), terminated=expand(terminated), truncated=expand(truncated),
            batch_size=[*self.batch_size, n], device=self.device)
        return TensorDict(
            leader_pose=pose1, leader_speed=v1.unsqueeze(-1), leader_steer=phi1.unsqueeze(-1), leader_target=target,
            leader_omega=omega1.unsqueeze(-1), leader_alpha=alpha1.unsqueeze(-1), leader_accel=accel1.unsqueeze(-1),
            leader_observation=lobs, step_count=steps, reached=reached.unsqueeze(-1),
            collision=collided.unsqueeze(-1), followers=followers,
            done=done, terminated=terminated, truncated=truncated, batch_size=self.batch_size, device=self.device)
