"""Follower transforms: the SPEC §6 observation (error history, formation-wide errors, normalisation)
and the residual hold (action repeat, an option beyond the paper).

Together, on :class:`hhypidrl.envs.FormationEnv`'s raw outputs, they build the follower
observation ``[B, N, 12 + 4(N-1)]`` (20 values for N = 3):
``[e/r_norm (2), dv/v_f,max (2), v/v_f,max, omega/omega_norm, a_long/a_norm, a_lat/a_norm,
peers (4 each: dx/r_norm, dy/r_norm, dvx/v_f,max, dvy/v_f,max), |e_{t-2}|/r_norm, |e_{t-1}|/r_norm,
mean e/r_norm, mean e_dist/r_norm]``.

Each transform returns values for every world on reset; ``EnvBase.reset`` keeps the old values of
worlds outside the ``"_reset"`` mask, so a partial reset restarts only the reset worlds' history.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Unbounded
from torchrl.envs.transforms import Transform

from ..config import FormationEnvConfig
from ..metrics import formation_mean_errors
from ..observations import GENERAL_FOLLOWER_OBS_NAMES, general_follower_observation

G = "followers"


def _unbounded_like(spec, last: int):
    return Unbounded(shape=(*spec.shape[:-1], last), dtype=spec.dtype, device=spec.device)


class ErrorHistory(Transform):
    """``out_key [B, N, 2] = [|e_{t-2}|, |e_{t-1}|]`` from ``in_key [B, N, 1] = |e_t|``; at reset
    both are ``|e_0|``. Stateless: the history travels in the tensordict."""

    def __init__(self, in_key=(G, "position_error"), out_key=(G, "error_history")):
        super().__init__(in_keys=[in_key], out_keys=[out_key])

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        e_t = tensordict.get(self.in_keys[0])
        hist = tensordict.get(self.out_keys[0])
        next_tensordict.set(self.out_keys[0], torch.cat((hist[..., 1:], e_t), -1))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        e0 = tensordict_reset.get(self.in_keys[0])
        tensordict_reset.set(self.out_keys[0], e0.expand(*e0.shape[:-1], 2).clone())
        return tensordict_reset

    def transform_observation_spec(self, observation_spec):
        observation_spec[self.out_keys[0]] = _unbounded_like(observation_spec[self.in_keys[0]], 2)
        return observation_spec


class FormationErrorFeature(Transform):
    """``out_key [B, N, 2]``: the formation-wide mean position and spacing error (the same for
    every follower), computed by :func:`hhypidrl.metrics.formation_mean_errors`, the AvgPosErr /
    AvgDistErr computation."""

    def __init__(self, pos_key=(G, "position_error"), spacing_key=(G, "spacing_error"),
                 out_key=(G, "formation_error")):
        super().__init__(in_keys=[pos_key, spacing_key], out_keys=[out_key])

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        pos, spacing = (next_tensordict.get(k)[..., 0] for k in self.in_keys)
        m_pos, m_sp = formation_mean_errors(pos, spacing)
        feat = torch.stack((m_pos, m_sp), -1).unsqueeze(-2).expand(*pos.shape, 2)
        next_tensordict.set(self.out_keys[0], feat.clone())
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        observation_spec[self.out_keys[0]] = _unbounded_like(observation_spec[self.in_keys[0]], 2)
        return observation_spec


FEATURE_KEYS = ("error", "rel_velocity", "leader_state", "peers", "error_history", "formation_error")


def follower_obs_scale(config: FormationEnvConfig, n_followers: int) -> torch.Tensor:
    """Divisors ``[12 + 4(N-1)]`` of SPEC §6, in the order of :data:`FEATURE_KEYS`."""
    r, v = config.formation.r_norm, config.follower.max_speed
    a = config.leader.max_accel
    own = [r, r, v, v]
    leader = [v, config.omega_norm, a, a]
    peers = [r, r, v, v] * (n_followers - 1)
    return torch.tensor(own + leader + peers + [r, r] + [r, r], dtype=torch.float32)


class FollowerObservationNorm(Transform):
    """Concatenate the per-follower features and divide by the SPEC §6 scales into
    ``out_key [B, N, 12 + 4(N-1)]``; the inputs are kept."""

    def __init__(self, config: FormationEnvConfig | None = None, n_followers: int = 3,
                 in_keys=tuple((G, k) for k in FEATURE_KEYS), out_key=(G, "observation")):
        super().__init__(in_keys=list(in_keys), out_keys=[out_key])
        self.register_buffer("scale", follower_obs_scale(config or FormationEnvConfig(), n_followers))

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        x = torch.cat([next_tensordict.get(k) for k in self.in_keys], -1)
        if x.shape[-1] != self.scale.numel():
            raise ValueError(f"FollowerObservationNorm expects {self.scale.numel()} feature values "
                             f"(n_followers mismatch?), got {x.shape[-1]}")
        next_tensordict.set(self.out_keys[0], x / self.scale.to(x))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        src = observation_spec[self.in_keys[0]]
        observation_spec[self.out_keys[0]] = _unbounded_like(src, self.scale.numel())
        return observation_spec


class GeneralFollowerObservation(Transform):
    """The formation-general follower observation ``out_key [B, N, 11]``
    (:func:`hhypidrl.observations.general_follower_observation`): own slot, own error and velocity error, the
    leader's speed and yaw rate, the peers pooled; the same width for any ``N`` (issue 21), so one actor can serve
    every follower of every formation. ``offsets [N, 2]`` are the env's slots (``FormationEnv.offsets``); where the
    env gives each world its own (a formation pool: ``(followers, "slot") [B, N, 2]``), those are used."""

    def __init__(self, config: FormationEnvConfig, offsets: torch.Tensor,
                 in_keys=((G, "error"), (G, "rel_velocity"), (G, "leader_state")), out_key=(G, "observation")):
        super().__init__(in_keys=list(in_keys), out_keys=[out_key])
        self.register_buffer("offsets", torch.as_tensor(offsets, dtype=torch.float32).clone())
        self.scales = (config.formation.r_norm, config.follower.max_speed, config.omega_norm)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        e, u, lead = (next_tensordict.get(k) for k in self.in_keys)
        slots = next_tensordict.get((self.in_keys[0][0], "slot"), None)
        slots = self.offsets if slots is None else slots
        next_tensordict.set(self.out_keys[0], general_follower_observation(e, u, lead, slots, *self.scales))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        observation_spec[self.out_keys[0]] = _unbounded_like(observation_spec[self.in_keys[0]],
                                                             len(GENERAL_FOLLOWER_OBS_NAMES))
        return observation_spec


def decision_steps(step_count: torch.Tensor, period: int) -> torch.Tensor:
    """Where a held residual is chosen anew: ``step_count % period == 0`` (so at every episode start)."""
    return step_count % period == 0


def held_action(proposed: torch.Tensor, held: torch.Tensor, step_count: torch.Tensor, period: int) -> torch.Tensor:
    """The residual executed at a step: ``proposed`` on :func:`decision_steps`, else ``held`` (the one
    executed last step). ``proposed, held [B, N, A]``, ``step_count [B, 1]``."""
    return torch.where(decision_steps(step_count, period).unsqueeze(-1), proposed, held)


class ResidualHold(Transform):
    """Action repeat for the residual: a new residual every ``period`` steps, held in between.

    On the way in (``inv``) the proposed ``(followers, action)`` is replaced by the held one except on
    decision steps (``step_count % period == 0``, so every episode starts with a decision); FF + PD still
    act every step. The held residual travels in the tensordict as ``held_key`` (stateless, like
    :class:`ErrorHistory`), so partial resets and several envs need no bookkeeping. The tensordict the
    collector keeps holds the *proposed* action; :func:`hhypidrl.agents.hold.decision_transitions` keeps
    the decision steps, whose proposal is what ran, and joins each one's ``period`` steps.
    """

    def __init__(self, period: int, action_key=(G, "action"), held_key=(G, "held_action"), step_key="step_count"):
        if period < 1:
            raise ValueError(f"ResidualHold needs period >= 1, got {period}")
        super().__init__(in_keys=[], out_keys=[held_key])
        self.period, self.action_key, self.held_key, self.step_key = period, action_key, held_key, step_key

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        executed = held_action(tensordict.get(self.action_key), tensordict.get(self.held_key),
                               tensordict.get(self.step_key), self.period)
        group = self.action_key[0]
        tensordict.set(group, tensordict.get(group).clone(False))         # leave the caller's action alone
        tensordict.set(self.action_key, executed)
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set(self.held_key, tensordict.get(self.action_key).clone())
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        like = tensordict_reset.get((self.action_key[0], "error"))
        tensordict_reset.set(self.held_key, torch.zeros_like(like))
        return tensordict_reset

    def transform_observation_spec(self, observation_spec):
        src = observation_spec[(self.action_key[0], "error")]
        observation_spec[self.held_key] = _unbounded_like(src, src.shape[-1])
        return observation_spec
