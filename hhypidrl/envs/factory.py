"""Factories returning ready-to-train environment stacks."""
from __future__ import annotations

from torchrl.envs import Compose

from ..config import LeaderEnvConfig
from ..transforms import FeasibilityObservation, LeaderFeasibility, LeaderObservationNorm
from ._reset_merge import RowMergeTransformedEnv
from .leader import AckermannNavEnv


def make_leader_env(config: LeaderEnvConfig | None = None, *, num_envs: int = 1, device=None,
                    seed: int | None = None) -> RowMergeTransformedEnv:
    """``AckermannNavEnv`` with the paper's normalised observation under ``"observation"``; with
    ``config.feasibility.enabled`` also :class:`LeaderFeasibility` on the action and, with
    ``feasibility.observe``, :class:`FeasibilityObservation` (``"observation" [B, 11]``)."""
    base = AckermannNavEnv(config, batch_size=[num_envs], device=device, seed=seed)
    cfg = base.config
    transforms = [LeaderObservationNorm(cfg.world, cfg.robot)]
    if cfg.feasibility.enabled:
        transforms.append(LeaderFeasibility(cfg.feasibility, cfg.robot, cfg.world))
        if cfg.feasibility.observe:
            transforms.append(FeasibilityObservation(cfg.feasibility, cfg.robot, cfg.world))
    return RowMergeTransformedEnv(base, Compose(*transforms))


def make_formation_env(config=None, *, num_envs: int = 1, device=None, seed: int | None = None,
                       leader_policy=None, compile_step: bool = False,
                       observation: str = "paper", formation_pool=None) -> RowMergeTransformedEnv:
    """``FormationEnv`` with the follower observation under ``("followers", "observation")``.

    ``observation = "paper"``: SPEC §6's ``[B, N, 12 + 4(N-1)]`` (20 values for N = 3) built by
    :class:`ErrorHistory`, :class:`FormationErrorFeature` and :class:`FollowerObservationNorm`; ``"general"``: the
    formation-general ``[B, N, 11]`` of :class:`GeneralFollowerObservation`, the same width for any ``N`` (issue 21).
    With ``control.residual_hold > 1`` also :class:`ResidualHold`. ``compile_step`` and ``formation_pool`` (a
    formation per world, drawn at each reset): see :class:`FormationEnv`.
    """
    from ..transforms import (ErrorHistory, FollowerObservationNorm, FormationErrorFeature, GeneralFollowerObservation,
                              ResidualHold)
    from .formation import FormationEnv
    if observation not in ("paper", "general"):
        raise ValueError(f"make_formation_env: observation must be 'paper' or 'general', got {observation!r}")
    base = FormationEnv(config, batch_size=[num_envs], device=device, seed=seed, leader_policy=leader_policy,
                        compile_step=compile_step, formation_pool=formation_pool)
    if observation == "general":
        transforms = [GeneralFollowerObservation(base.config, base.offsets)]
    else:
        transforms = [ErrorHistory(), FormationErrorFeature(), FollowerObservationNorm(base.config, base.n_followers)]
    if base.config.control.use_rl and base.config.control.residual_hold > 1:
        transforms.append(ResidualHold(base.config.control.residual_hold))
    return RowMergeTransformedEnv(base, Compose(*transforms))
