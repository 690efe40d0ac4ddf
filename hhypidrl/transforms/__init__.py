"""Reusable TorchRL transforms: the paper's observation features and the residual hold."""
from .follower import (ErrorHistory, FollowerObservationNorm, FormationErrorFeature, ResidualHold, decision_steps,
                       follower_obs_scale, held_action)
from .leader import LeaderObservationNorm

__all__ = ["LeaderObservationNorm", "ErrorHistory", "FormationErrorFeature", "FollowerObservationNorm",
           "ResidualHold", "decision_steps", "follower_obs_scale", "held_action"]
