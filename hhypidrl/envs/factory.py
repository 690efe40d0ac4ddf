"""Factories returning ready-to-train environment stacks."""
from __future__ import annotations

from torchrl.envs import TransformedEnv

from ..config import LeaderEnvConfig
from ..transforms import LeaderObservationNorm
from .leader import AckermannNavEnv


def make_leader_env(config: LeaderEnvConfig | None = None, *, num_envs: int = 1, device=None,
                    seed: int | None = None) -> TransformedEnv:
    """``AckermannNavEnv`` with the paper's normalised observation under ``"observation"``."""
    base = AckermannNavEnv(config, batch_size=[num_envs], device=device, seed=seed)
    return TransformedEnv(base, LeaderObservationNorm(base.config.world, base.config.robot))
