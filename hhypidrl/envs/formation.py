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
With follower actuation disturbances on (``config.disturbance``, docs/disturbances.md), also
``drift [B, 2]``, ``("followers", "gain") [B, N, 1]`` and ``("followers", "motor_velocity") [B, N, 2]``
(the lag state; ``velocity`` is then the actual velocity); with leader sensing disturbances on,
``leader_history [B, K+1, 4]`` (true ``(x, y, theta, v)``, newest first) and ``leader_sensed [B, 7]``
(what the followers' law and observation use; ``error``, ``rel_velocity`` and ``leader_state`` are
then computed from it, while ``desired_position``, ``position_error`` and rewards stay true).
With a ``formation_pool [P, N, 2]`` (issue 21) every world draws its own formation from the pool at each reset,
kept in ``("followers", "slot") [B, N, 2]``: the slots, the law, the leader's limit and the rewards use each world's
own (``feasibility.formation`` is then ignored).
With ``config.feasibility.enabled`` the leader's action is limited (:class:`hhypidrl.transforms.LeaderFeasibility`)
so that every slot of ``feasibility.formation`` stays at most ``kappa v_f,max`` fast; with
``control.ff_source = "intent"`` the followers' feed-forward uses the leader's commanded step (its
``v_{t+1}``, ``omega_{t+1}``, broadcast). The broadcast shares the leader message's link: with leader sensing
disturbances on it arrives ``leader_delay`` steps late (no noise: it is a digital command), kept in
``leader_intent_history [B, K+1, 2]`` (``(v, omega)`` commanded, newest first; zeros at reset, the leader at rest).
With ``control.leader_estimator`` on (and leader sensing on) the broadcast is kept whatever the feed-forward, and
``leader_sensed`` is the estimate of the leader now (:mod:`hhypidrl.leader_estimator`); ``kalman`` adds
``leader_filter_mean [B, 3]`` and ``leader_filter_cov [B, 3, 3]`` (the filtered pose ``k`` steps ago).
With ``control.preview_horizon = H > 1`` the followers' law previews the leader's plan (:mod:`hhypidrl.preview`), kept
in ``leader_preview [B, H-1, 5]`` (the leader's ``(x, y, theta, v, phi)`` after each of its next ``H - 1`` steps).
With ``control.disturbance_observer`` the followers' command passes through the observer
(:mod:`hhypidrl.disturbance_observer`), which keeps ``("followers", k)`` for k in ``observer_model [B, N, 2]``,
``observer_theta [B, N, 3]`` (estimated gain and drift) and ``observer_cov [B, N, 3, 3]``.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from ..config import FormationEnvConfig
from .. import disturbances as dist
from .. import disturbance_observer as dob
from .. import leader_estimator as est
from ..control import (error_rate, hm_drl_command, leader_angular_acceleration, leader_angular_velocity,
                       position_error_local)
from ..formations import (collisions_from_distances, desired_positions, formation_offsets, leader_distances,
                          pairwise_distances, sample_follower_positions, validate_offsets)
from ..geometry import outside_world, world_to_local
from ..kinematics import ackermann_step, limit_velocity_change, omni_step, saturate_follower_velocity, yaw_rate
from ..metrics import position_errors, spacing_errors_from_distances
from ..observations import follower_obs_dim, leader_raw_observation, normalize_leader_observation
from ..preview import preview_plan, preview_window
from ..rewards import follower_reward_terms
from ..spawn import sample_start_and_target
from ._reset_merge import RowResetMerge
from ._tensordict import fast_tensordict

FOLLOWER_REWARD_TERMS = ("pos", "spacing", "holding", "progress", "proximity", "terminal")
GROUP = "followers"


def _default_leader_policy(device):
    from ..agents.leader import load_leader_policy
    return load_leader_policy(path=None, device=device)


class FormationEnv(RowResetMerge, EnvBase):
    """``B`` independent leader-follower worlds stepped as tensors.

    ``leader_policy`` maps a TensorDict (batch ``[B]``) holding the normalised 8-value
    ``"observation"`` to ``"action" [B, 2]`` in ``[-1, 1]``; by default the shipped trained leader
    (``hhypidrl.agents.leader.load_leader_policy``). ``compile_step=True`` runs ``_step`` (dynamics,
    leader policy, rewards) through ``torch.compile`` as one graph: faster at large ``B``
    (docs/performance.md), equal to the eager step up to float rounding, a few seconds to compile.
    """

    batch_locked = True

    def __init__(self, config: FormationEnvConfig | None = None, *, batch_size=(1,), device=None,
                 seed: int | None = None, leader_policy: TensorDictModuleBase | None = None,
                 compile_step: bool = False, formation_pool: torch.Tensor | None = None):
        batch_size = torch.Size(batch_size if not isinstance(batch_size, int) else [batch_size])
        if len(batch_size) != 1 or batch_size[0] < 1:
            raise ValueError(f"FormationEnv needs batch_size=[B] with B >= 1, got {list(batch_size)}")
        super().__init__(device=device, batch_size=batch_size)
        self.config = config if config is not None else FormationEnvConfig()
        if not isinstance(self.config, FormationEnvConfig):
            raise TypeError(f"config must be a FormationEnvConfig, got {type(self.config).__name__}")
        self.formation_pool = None if formation_pool is None else _checked_pool(formation_pool, self.config)
        offsets = formation_offsets(self.config.formation, self.config.follower) if formation_pool is None \
            else self.formation_pool[0]
        self.offsets = offsets = offsets.to(self.device)
        self.d_star = pairwise_distances(offsets)
        self.n_followers = int(offsets.shape[0])
        self._group_batch = torch.Size([*batch_size, self.n_followers])
        self._make_peer_index(self.n_followers)
        self.leader_policy = leader_policy if leader_policy is not None else _default_leader_policy(self.device)
        self.leader_limit, self.leader_limit_features = self._make_feasibility()
        d = self.config.disturbance
        self._actuation, self._sensing = d.actuation_enabled, d.sensing_enabled
        ctl = self.config.control
        self._intent = ctl.ff_source == "intent"
        self._estimator = ctl.leader_estimator if self._sensing else "none"
        self._command_link = self._sensing and (self._intent or self._estimator != "none")
        self._plan = self._command_link and ctl.leader_plan and self.config.disturbance.leader_delay > 0
        self._broadcast = self.config.disturbance.leader_delay + 1 if self._plan else 1
        self._kept_steps = max(ctl.preview_horizon - 1, 0)     # the leader's plan the preview law keeps (0: none)
        if self._estimator == "kalman":
            like = torch.zeros((), device=self.device)
            self._kalman_q = est.noise_covariance(ctl.kalman_process_pos_std, ctl.kalman_process_heading_std, like)
            self._kalman_r = est.noise_covariance(ctl.kalman_pos_std, ctl.kalman_heading_std, like)
        self._lag_a = dist.lag_coefficient(self.config.world.dt, d.lag_tau)
        fol = self.config.follower
        self._max_dv = fol.max_accel * self.config.world.dt if fol.accel_limited else None
        self._observer = ctl.disturbance_observer
        self._observer_a = dist.lag_coefficient(self.config.world.dt, ctl.observer_lag_tau)
        self.rng = torch.Generator()
        self._make_specs()
        self.set_seed(0 if seed is None else seed)
        if compile_step:
            self._step = torch.compile(self._step, dynamic=False)

    def _make_feasibility(self) -> tuple:
        """The leader's action limit and observation features (``None`` where off), on the env's device."""
        from ..transforms import FeasibilityObservation, LeaderFeasibility
        f, cfg = self.config.feasibility, self.config
        if not f.enabled:
            return None, None
        offsets = (formation_offsets(f.formation, cfg.follower) if self.formation_pool is None
                   else self.formation_pool[0]).to(self.device)
        limit = LeaderFeasibility(f, cfg.leader, cfg.world, offsets=offsets).to(self.device)
        features = FeasibilityObservation(f, cfg.leader, cfg.world, offsets=offsets).to(self.device) if f.observe else None
        return limit, features

    def _make_peer_index(self, n: int) -> None:
        """``peer_index [N, N-1]``: the other followers of each follower, in index order."""
        full = torch.arange(n).expand(n, n)
        keep = ~torch.eye(n, dtype=torch.bool)
        self.peer_index = full[keep].view(n, n - 1).to(self.device)

    @property
    def obs_dim(self) -> int:
        """Length of the follower observation built by the transforms: ``12 + 4(N-1)``."""
        return follower_obs_dim(self.n_followers)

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
        extra = {}
        if self.formation_pool is not None:
            followers["slot"] = flt(*na, 2)
        if self._actuation:
            followers["gain"], followers["motor_velocity"] = flt(*na, 1), flt(*na, 2)
            extra["drift"] = flt(*bs, 2)
        if self._observer:
            followers["observer_model"], followers["observer_theta"] = flt(*na, 2), flt(*na, 3)
            followers["observer_cov"] = flt(*na, 3, 3)
        if self._sensing:
            extra["leader_history"] = flt(*bs, self.config.disturbance.leader_delay + 1, 4)
            extra["leader_sensed"] = flt(*bs, len(dist.SENSED_FIELDS))
        if self._command_link:
            extra["leader_intent_history"] = flt(*bs, self.config.disturbance.leader_delay + 1, 2 * self._broadcast)
        if self._estimator == "kalman":
            extra["leader_filter_mean"], extra["leader_filter_cov"] = flt(*bs, 3), flt(*bs, 3, 3)
        if self._kept_steps:
            extra["leader_preview"] = flt(*bs, self._kept_steps, 5)
        self.full_observation_spec = Composite(
            leader_pose=flt(*bs, 3), leader_speed=flt(*bs, 1), leader_steer=flt(*bs, 1), leader_target=flt(*bs, 2),
            leader_omega=flt(*bs, 1), leader_alpha=flt(*bs, 1), leader_accel=flt(*bs, 1),
            leader_observation=flt(*bs, 8),
            step_count=Unbounded(shape=(*bs, 1), dtype=torch.int64, device=dev),
            reached=flag(*bs, 1), collision=flag(*bs, 1),
            followers=followers, **extra, shape=bs, device=dev)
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

    def _slots(self, f: TensorDictBase) -> torch.Tensor:
        """The followers' slots: each world's own ``[B, N, 2]`` with a formation pool, else the env's ``[N, 2]``."""
        return self.offsets if self.formation_pool is None else f.get("slot")

    def _follower_features(self, p: torch.Tensor, vel: torch.Tensor, pose: torch.Tensor, v: torch.Tensor,
                           omega: torch.Tensor, accel: torch.Tensor, sensed: torch.Tensor | None = None,
                           offsets: torch.Tensor | None = None) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """Per-follower raw features at one state (tensors as in the module docstring), and the
        follower-follower distances ``[B, N, N]`` they were computed from (reused by the step).
        ``sensed [B, 7]`` (leader sensing on) replaces the true leader in the controller's features;
        ``offsets [B, N, 2]`` are the worlds' own slots (a formation pool), else the env's."""
        b, n = p.shape[:2]
        offsets = self.offsets if offsets is None else offsets
        d_star = self.d_star if offsets.ndim == 2 else pairwise_distances(offsets)
        p_d = desired_positions(pose[:, :2], pose[:, 2], offsets)
        p_true = p_d
        if sensed is not None:
            pose, v, omega, accel = sensed[:, :3], sensed[:, 3], sensed[:, 4], sensed[:, 6]
            p_d = desired_positions(pose[:, :2], pose[:, 2], offsets)
        theta = pose[:, 2]
        e = position_error_local(p, p_d, theta)
        lead_vel = torch.stack((v, torch.zeros_like(v)), -1).unsqueeze(-2)
        rel_vel = world_to_local(vel, theta.unsqueeze(-1)) - lead_vel
        lead = torch.stack((v, omega, accel, v * omega), -1).unsqueeze(-2).expand(-1, n, 4)
        pv = torch.cat((p, vel), -1)
        peers = (pv.index_select(1, self.peer_index.flatten()).view(b, n, n - 1, 4) - pv.unsqueeze(-2)).flatten(-2)
        d_ff = pairwise_distances(p)
        feats = {"desired_position": p_true, "error": e, "rel_velocity": rel_vel, "leader_state": lead.contiguous(),
                 "peers": peers, "position_error": position_errors(p, p_true).unsqueeze(-1),
                 "spacing_error": spacing_errors_from_distances(d_ff, d_star).unsqueeze(-1)}
        return feats, d_ff

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        """Fresh worlds for the rows in ``"_reset"`` (all without it). Only those rows are drawn and
        computed; the other rows of the returned tensordict are zeros, which ``EnvBase.reset`` discards."""
        cfg, B, dev = self.config, self.batch_size[0], self.device
        mask = None if tensordict is None else tensordict.get("_reset", None)
        rows = None if mask is None else mask.view(-1).nonzero().view(-1)
        k = B if rows is None else rows.numel()
        start, target, heading = sample_start_and_target(k, cfg.world, cfg.leader, self.rng)
        offsets = None
        if self.formation_pool is not None:
            offsets = self.formation_pool[torch.randint(self.formation_pool.shape[0], (k,), generator=self.rng)]
        p_d = desired_positions(start, heading, (self.offsets if offsets is None else offsets).cpu())
        p = sample_follower_positions(p_d, start, cfg.follower, self.rng, cfg.spawn_tries)
        pose = torch.cat((start, heading.unsqueeze(-1)), -1).to(dev)
        state = self._initial_state(pose, target.to(dev), p.to(dev), self._initial_disturbances(pose),
                                    None if offsets is None else offsets.to(dev))
        if rows is not None:
            state = _scatter_rows(state, rows, B)
        return fast_tensordict({**state, GROUP: fast_tensordict(state[GROUP], self._group_batch, dev)},
                               self.batch_size, dev)

    def _randn(self, *shape: int, std: float | torch.Tensor) -> torch.Tensor:
        """Gaussian noise of ``std`` from the env's generator, on the env's device."""
        return (torch.randn(*shape, generator=self.rng) * std).to(self.device)

    def _initial_disturbances(self, pose: torch.Tensor) -> tuple[dict, dict]:
        """Per-episode disturbance state of ``k`` fresh worlds: ``(root keys, follower keys)``."""
        d, k, n, dev = self.config.disturbance, pose.shape[0], self.n_followers, self.device
        root, group = {}, {}
        if self._actuation:
            group["gain"] = dist.sample_gains(k, n, d.gain_spread, self.rng).to(dev)
            group["motor_velocity"] = torch.zeros(k, n, 2, device=dev)
            root["drift"] = dist.sample_drift(k, d.drift_speed, self.rng).to(dev)
        if self._observer:
            group["observer_model"] = torch.zeros(k, n, 2, device=dev)
            group["observer_theta"], group["observer_cov"] = dob.observer_init(
                k, n, p0=self.config.control.observer_p0, device=dev)
        if self._sensing:
            msg = torch.cat((pose, torch.zeros(k, 1, device=dev)), -1)
            root["leader_history"] = msg.unsqueeze(1).expand(k, d.leader_delay + 1, 4).clone()
            message = self._sense(dist.delayed(root["leader_history"]))
            root["leader_sensed"] = dist.sensed_leader_state(message, None, self.config.world.dt)
            if self._estimator == "kalman":
                root["leader_filter_mean"], root["leader_filter_cov"] = est.kalman_init(message[:, :3], self._kalman_r)
        if self._command_link:
            root["leader_intent_history"] = torch.zeros(k, d.leader_delay + 1, 2 * self._broadcast, device=dev)
        return root, group

    def _sense(self, message: torch.Tensor) -> torch.Tensor:
        """The leader message ``[B, 4]`` as the followers sense it: plus noise, if any."""
        d = self.config.disturbance
        std = torch.tensor([d.leader_pos_noise, d.leader_pos_noise, d.leader_heading_noise, d.leader_speed_noise])
        return dist.noisy_message(message, self._randn(*message.shape, std=std) if bool(std.any()) else None)

    def _initial_state(self, pose: torch.Tensor, goal: torch.Tensor, p: torch.Tensor,
                       disturbance: tuple[dict, dict] = ({}, {}), offsets: torch.Tensor | None = None) -> dict:
        """The reset state of ``k`` worlds as a nested dict: leader at rest at ``pose [k, 3]``
        heading for ``goal [k, 2]``, followers at ``p [k, N, 2]``, disturbance state from
        :meth:`_initial_disturbances`, each world's slots ``offsets [k, N, 2]`` with a formation pool."""
        k, n, dev = pose.shape[0], self.n_followers, self.device
        d_root, d_group = disturbance
        zeros = torch.zeros(k, device=dev)
        vel = torch.zeros(k, n, 2, device=dev)
        feats, _ = self._follower_features(p, vel, pose, zeros, zeros, zeros, d_root.get("leader_sensed"), offsets)
        if offsets is not None:
            d_group = {**d_group, "slot": offsets}
        z1 = zeros.unsqueeze(-1)
        no = torch.zeros(k, 1, dtype=torch.bool, device=dev)
        no_n = torch.zeros(k, n, 1, dtype=torch.bool, device=dev)
        zn = torch.zeros(k, n, 1, device=dev)
        followers = {"position": p, "velocity": vel, "error_rate": torch.zeros_like(vel), **feats,
                     "reward_terms": {t: zn.clone() for t in FOLLOWER_REWARD_TERMS},
                     "done": no_n, "terminated": no_n.clone(), "truncated": no_n.clone(), **d_group}
        if self._kept_steps:                              # rolled at the episode's first step (step_count 0)
            d_root = {**d_root, "leader_preview": torch.zeros(k, self._kept_steps, 5, device=dev)}
        return {**d_root, "leader_pose": pose, "leader_speed": z1, "leader_steer": z1.clone(), "leader_target": goal,
                "leader_omega": z1.clone(), "leader_alpha": z1.clone(), "leader_accel": z1.clone(),
                "leader_observation": leader_raw_observation(pose[:, 0], pose[:, 1], pose[:, 2], zeros, goal),
                "step_count": torch.zeros(k, 1, dtype=torch.int64, device=dev), "reached": no,
                "collision": no.clone(), GROUP: followers, "done": no.clone(), "terminated": no.clone(),
                "truncated": no.clone()}

    def leader_move(self, pose: torch.Tensor, v: torch.Tensor, phi: torch.Tensor, action: torch.Tensor,
                    offsets: torch.Tensor | None = None) -> tuple:
        """One Ackermann step of the leader from ``pose [B, 3]``, speed and steer ``[B]`` under ``action [B, 2]``
        (limited first if ``feasibility.enabled``, for the worlds' own slots ``offsets [B, N, 2]`` where given):
        ``(x, y, theta, v, phi)`` after it, each ``[B]``."""
        lead = self.config.leader
        if self.leader_limit is not None:
            action = self.leader_limit.limit(action, v, phi, offsets)
        return ackermann_step(pose[:, 0], pose[:, 1], pose[:, 2], v, phi, action[:, 0], action[:, 1],
                              dt=self.config.world.dt, wheelbase=lead.wheelbase, max_speed=lead.max_speed,
                              max_accel=lead.max_accel, max_steer=lead.max_steer, max_steer_rate=lead.max_steer_rate)

    def leader_action(self, leader_observation: torch.Tensor, leader_steer: torch.Tensor | None = None,
                      offsets: torch.Tensor | None = None) -> torch.Tensor:
        """Run the leader policy on the normalised observation ``[B, 8]`` -> action ``[B, 2]``. With
        ``feasibility.observe`` the policy sees 11 values: the limit features need ``leader_steer [B]`` (and the
        worlds' own slots ``offsets [B, N, 2]`` with a formation pool)."""
        cfg = self.config
        obs = normalize_leader_observation(leader_observation, cfg.world, cfg.leader)
        if self.leader_limit_features is not None:
            if leader_steer is None:
                raise ValueError("FormationEnv.leader_action: feasibility.observe needs leader_steer")
            obs = torch.cat((obs, self.leader_limit_features.features(leader_observation[:, 3], leader_steer,
                                                                      offsets)), -1)
        mode = ExplorationType.DETERMINISTIC if cfg.leader_deterministic else ExplorationType.RANDOM
        with torch.no_grad(), set_exploration_type(mode):
            out = self.leader_policy(fast_tensordict({"observation": obs}, obs.shape[:1], self.device))
        return out.get("action").clamp(-1.0, 1.0)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        cfg, world, lead, fol = self.config, self.config.world, self.config.leader, self.config.follower
        dt, n = world.dt, self.n_followers
        pose, target = tensordict.get("leader_pose"), tensordict.get("leader_target")
        v, phi = tensordict.get("leader_speed")[:, 0], tensordict.get("leader_steer")[:, 0]
        omega, alpha = tensordict.get("leader_omega")[:, 0], tensordict.get("leader_alpha")[:, 0]
        f = tensordict.get(GROUP)
        e_t = f.get("error")
        slots = self._slots(f)
        pooled = None if self.formation_pool is None else slots
        # leader: action from the state at t
        x, y, th, v1, phi1 = self.leader_move(pose, v, phi, self.leader_action(tensordict.get("leader_observation"),
                                                                               phi, pooled), pooled)
        # followers: command from the state at t (as sensed, with leader sensing disturbances) and, with the
        # intent feed-forward, the leader's commanded step (as received over the link: late by the delay)
        d_root, d_group = {}, {}
        s = tensordict.get("leader_sensed") if self._sensing else None
        lead_c = (pose[:, 2], v, omega, alpha) if s is None else (s[:, 2], s[:, 3], s[:, 4], s[:, 5])
        intent = (None, None)
        if self._intent or self._command_link:
            commanded = torch.stack((v1, yaw_rate(v1, phi1, lead.wheelbase)), -1)
            if self._command_link:
                broadcast = commanded
                if self._plan:
                    broadcast = torch.cat((commanded, self._leader_plan(x, y, th, v1, phi1, target, pooled)), -1)
                d_root["leader_intent_history"] = dist.push_history(tensordict.get("leader_intent_history"),
                                                                    broadcast)
                commanded = dist.delayed(d_root["leader_intent_history"])[:, -2:]
            if self._intent:
                intent = (commanded[:, 0], commanded[:, 1])
        preview = None
        if cfg.control.preview_horizon:
            preview, kept = self._preview((x, y, th, v1, phi1), target, tensordict, slots)
            d_root.update(kept)
        cmd = hm_drl_command(error=e_t, error_rate=f.get("error_rate"), leader_theta=lead_c[0],
                             leader_v=lead_c[1], omega=lead_c[2], alpha=lead_c[3], offsets=slots,
                             action=f.get("action"), dt=dt, control=cfg.control, follower=fol,
                             leader_v_next=intent[0], omega_next=intent[1], preview=preview)
        vel = cmd["v_world"]
        if self._observer:
            vel, model1 = self._compensate(vel, f)
        if self._actuation:
            vel, d_group = self._actuate(vel, tensordict)
            d_root["drift"] = tensordict.get("drift")
        elif self._max_dv is not None:
            vel = limit_velocity_change(f.get("velocity"), vel, self._max_dv)
        if self._observer:
            d_group.update(self._observe(f, model1, vel))
        p = omni_step(f.get("position"), vel, dt)
        pose1 = torch.stack((x, y, th), -1)
        omega1 = leader_angular_velocity(th, pose[:, 2], dt)
        alpha1 = leader_angular_acceleration(omega1, omega, dt)
        accel1 = (v1 - v) / dt
        if self._sensing:
            d_root.update(self._sense_step(tensordict, pose1, v1, d_root.get("leader_intent_history")))
        feats, d_ff = self._follower_features(p, vel, pose1, v1, omega1, accel1, d_root.get("leader_sensed"), pooled)
        if pooled is not None:
            d_group["slot"] = pooled
        rate1 = error_rate(feats["error"], e_t, f.get("error_rate"), dt, cfg.control)
        # events and rewards at t+1
        lobs = leader_raw_observation(x, y, th, v1, target)
        reached = lobs[:, 6] < lead.target_radius
        outside = outside_world(x, y, world.width, world.height)
        d_fl = leader_distances(p, pose1[:, :2])
        collided = collisions_from_distances(d_ff, d_fl, fol)
        terms = follower_reward_terms(
            e=feats["position_error"][..., 0], e_prev=f.get("position_error")[..., 0],
            e_dist=feats["spacing_error"][..., 0], d_leader=d_fl, d_peers=d_ff,
            collided=collided, reached=reached, cfg=cfg.reward)
        reward = torch.stack(tuple(terms.values()), 0).sum(0).unsqueeze(-1)
        steps = tensordict.get("step_count") + 1
        terminated = (reached | outside | collided).unsqueeze(-1)
        truncated = (steps >= world.max_steps) & ~terminated
        done = terminated | truncated
        expand = lambda t: t.unsqueeze(-2).expand(-1, n, 1).clone()  # noqa: E731
        followers = fast_tensordict(
            {"position": p, "velocity": vel, "error_rate": rate1, **feats,
             "reward_terms": {k: t.unsqueeze(-1) for k, t in terms.items()},
             "reward": reward, "done": expand(done), "terminated": expand(terminated),
             "truncated": expand(truncated), **d_group}, self._group_batch, self.device)
        return fast_tensordict({
            **d_root, "leader_pose": pose1, "leader_speed": v1.unsqueeze(-1), "leader_steer": phi1.unsqueeze(-1),
            "leader_target": target, "leader_omega": omega1.unsqueeze(-1), "leader_alpha": alpha1.unsqueeze(-1),
            "leader_accel": accel1.unsqueeze(-1), "leader_observation": lobs, "step_count": steps,
            "reached": reached.unsqueeze(-1), "collision": collided.unsqueeze(-1), GROUP: followers,
            "done": done, "terminated": terminated, "truncated": truncated}, self.batch_size, self.device)

    def _compensate(self, v_des: torch.Tensor, f: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """``control.disturbance_observer``: the command ``[B, N, 2]`` that makes the followers move at the law's
        ``v_des`` under their estimated gain, drift and lag, saturated, and the motor model after sending it (the
        sent command, so nothing winds up: :mod:`hhypidrl.disturbance_observer`)."""
        theta, model = f.get("observer_theta"), f.get("observer_model")
        sent = saturate_follower_velocity(dob.compensate(v_des, theta, model, self._observer_a), self.config.follower)
        max_change = None if self._max_dv is None else self._max_dv / theta[..., :1]
        return sent, dob.lag_model_step(model, sent, self._observer_a, max_change)

    def _observe(self, f: TensorDictBase, model1: torch.Tensor, vel: torch.Tensor) -> dict:
        """The observer's update from the motor model and the realised velocity ``[B, N, 2]`` (the followers
        measure their own motion)."""
        ctl = self.config.control
        theta, cov = dob.observer_update(f.get("observer_theta"), f.get("observer_cov"), model1, vel,
                                         ctl.observer_forgetting, ctl.observer_p0)
        return {"observer_model": model1, "observer_theta": theta, "observer_cov": cov}

    def _actuate(self, v_cmd: torch.Tensor, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """Follower actuation disturbances: gain, lag, drift, noise on the commands ``[B, N, 2]``.
        Returns the actual velocities and the new follower-group disturbance state."""
        d, f = self.config.disturbance, tensordict.get(GROUP)
        noise = self._randn(*v_cmd.shape, std=d.velocity_noise) if d.velocity_noise else None
        vel, motor = dist.actuate(v_cmd, f.get("motor_velocity"), f.get("gain"), tensordict.get("drift"), noise,
                                  self._lag_a, self._max_dv)
        return vel, {"gain": f.get("gain"), "motor_velocity": motor}

    def _sense_step(self, tensordict: TensorDictBase, pose1: torch.Tensor, v1: torch.Tensor,
                    commands: torch.Tensor | None) -> dict:
        """Leader sensing disturbances: push the true leader at ``t+1`` into the history and sense the
        delayed, noisy message. Returns the new ``leader_history`` and ``leader_sensed`` (and filter state).

        With ``control.leader_estimator`` on, ``leader_sensed`` is the estimate of the leader at ``t+1`` from the
        message ``P_{t+1-k}`` and the received commands ``commands [B, k+1, 2]`` (``I_t ... I_{t-k}``, newest
        first; the followers hold ``I_{t+1-k}`` and older): ``kalman`` filters the message with ``I_{t-k}`` (which
        moved the leader to ``t+1-k``), then both roll it ``k`` steps ahead with ``I_{t+1-k}``
        (:mod:`hhypidrl.leader_estimator`)."""
        dt, k = self.config.world.dt, self.config.disturbance.leader_delay
        history = dist.push_history(tensordict.get("leader_history"), torch.cat((pose1, v1.unsqueeze(-1)), -1))
        message, previous = self._sense(dist.delayed(history)), tensordict.get("leader_sensed")
        out = {"leader_history": history}
        if self._estimator == "none":
            out["leader_sensed"] = dist.sensed_leader_state(message, previous, dt)
            return out
        commands = commands.unflatten(-1, (self._broadcast, 2))
        pose, received = message[:, :3], commands[:, max(k - 1, 0)]
        if self._estimator == "kalman":
            pose, cov = est.kalman_step(tensordict.get("leader_filter_mean"), tensordict.get("leader_filter_cov"),
                                        commands[:, k, 0], pose, dt, self._kalman_q, self._kalman_r)
            out["leader_filter_mean"], out["leader_filter_cov"] = pose, cov
        if self._plan:
            pose, newest = est.roll_plan(pose, received[:, :k], dt), received[:, k - 1]
        else:
            newest = received[:, 0]
            pose = est.roll_forward(pose, newest, k, dt)
        out["leader_sensed"] = est.estimated_state(pose, newest, previous, dt)
        return out

    def leader_rollout(self, x: torch.Tensor, y: torch.Tensor, th: torch.Tensor, v: torch.Tensor, phi: torch.Tensor,
                       target: torch.Tensor, steps: int, offsets: torch.Tensor | None = None) -> list[tuple]:
        """The leader's next ``steps`` states ``(x, y, theta, v, phi)`` (each ``[B]``), from rolling its own policy
        and limits forward from the state given. Exact for a deterministic leader: it is the motion it will drive
        unless its episode ends."""
        states = []
        for _ in range(steps):
            obs = leader_raw_observation(x, y, th, v, target)
            x, y, th, v, phi = self.leader_move(torch.stack((x, y, th), -1), v, phi,
                                                self.leader_action(obs, phi, offsets), offsets)
            states.append((x, y, th, v, phi))
        return states

    def _leader_plan(self, x: torch.Tensor, y: torch.Tensor, th: torch.Tensor, v: torch.Tensor, phi: torch.Tensor,
                     target: torch.Tensor, offsets: torch.Tensor | None = None) -> torch.Tensor:
        """``control.leader_plan``: the leader's next ``k`` commands ``[B, 2k]`` (``I_{t+1} ... I_{t+k}``, each
        ``(v, omega)``) of :meth:`leader_rollout` from its new state."""
        states = self.leader_rollout(x, y, th, v, phi, target, self.config.disturbance.leader_delay, offsets)
        return torch.cat([torch.stack((s[3], yaw_rate(s[3], s[4], self.config.leader.wheelbase)), -1)
                          for s in states], -1)

    def _leader_future(self, new_state: tuple, target: torch.Tensor, tensordict: TensorDictBase,
                       pooled: torch.Tensor | None) -> torch.Tensor:
        """The leader's states ``[B, H - 1, 5]`` after the next ``H - 1`` steps of its plan from ``new_state``
        (:meth:`leader_rollout`). A deterministic leader's plan only grows at its end, so the last step's
        (``leader_preview``) is shifted and rolled one step on; worlds that start an episode roll all ``H - 1``."""
        now = torch.stack(new_state, -1)
        cached = tensordict.get("leader_preview")
        last = torch.stack(self.leader_rollout(*cached[:, -1].unbind(-1), target, 1, pooled)[0], -1)
        future = torch.cat((cached[:, 1:], last.unsqueeze(1)), 1)
        fresh = (tensordict.get("step_count")[:, 0] == 0).nonzero().view(-1)
        if fresh.numel():
            sub = self.leader_rollout(*now[fresh].unbind(-1), target[fresh], self._kept_steps,
                                      None if pooled is None else pooled[fresh])
            future = future.index_copy(0, fresh, torch.stack([torch.stack(s, -1) for s in sub], 1))
        return future

    def _preview(self, new_state: tuple, target: torch.Tensor, tensordict: TensorDictBase,
                 slots: torch.Tensor) -> tuple[torch.Tensor, dict]:
        """``control.preview_horizon = H``: the preview law's velocity ``[B, N, 2]`` (world frame) for every
        follower, over its slot after the leader's step (``new_state``) and the next ``H - 1`` of its plan
        (:meth:`_leader_future`), from the follower's position and velocity (:mod:`hhypidrl.preview`); and the
        plan to keep (``{"leader_preview": [B, H - 1, 5]}``, empty for ``H = 1``)."""
        ctl, fol, dt = self.config.control, self.config.follower, self.config.world.dt
        f = tensordict.get(GROUP)
        pooled = None if self.formation_pool is None else slots
        states, kept = torch.stack(new_state, -1).unsqueeze(1), {}
        if self._kept_steps:
            kept["leader_preview"] = self._leader_future(new_state, target, tensordict, pooled)
            states = torch.cat((states, kept["leader_preview"]), 1)
        ahead = torch.stack([desired_positions(states[:, k, :2], states[:, k, 2], slots)
                             for k in range(states.shape[1])], -2)
        window = preview_window(ahead, f.get("desired_position"), ctl.preview_extrapolate)
        a_f = ctl.law_accel if ctl.law_accel > 0 else fol.max_accel
        return preview_plan(f.get("position"), f.get("velocity"), window, fol.max_speed, a_f, dt,
                            iters=ctl.preview_iters)[..., 0, :], kept


def _checked_pool(pool, config: FormationEnvConfig) -> torch.Tensor:
    """``formation_pool`` as a float32 ``[P, N, 2]`` tensor, each formation checked like a user's
    (:func:`hhypidrl.formations.validate_offsets`); one line naming it if not."""
    pool = torch.as_tensor(pool, dtype=torch.float32)
    if pool.ndim != 3 or pool.shape[0] < 1 or pool.shape[1] < 1 or pool.shape[2] != 2:
        raise ValueError(f"FormationEnv: formation_pool must be [P, N, 2] with P, N >= 1, got {list(pool.shape)}")
    for k in range(pool.shape[0]):
        try:
            validate_offsets(pool[k].tolist(), config.follower)
        except ValueError as err:
            raise ValueError(f"FormationEnv: formation_pool[{k}]: {err}") from None
    return pool


def _scatter_rows(state: dict, rows: torch.Tensor, B: int) -> dict:
    """Place the ``[k, ...]`` tensors of a nested dict at ``rows`` of zero ``[B, ...]`` tensors."""
    out = {}
    for key, value in state.items():
        if isinstance(value, dict):
            out[key] = _scatter_rows(value, rows, B)
        else:
            out[key] = value.new_zeros((B, *value.shape[1:])).index_copy_(0, rows, value)
    return out
