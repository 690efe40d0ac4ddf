"""Reusable TorchRL transforms for the paper's observation features."""
from .follower import (ErrorHistory, FollowerObservationNorm, FormationErrorFeature, ResidualHold, follower_obs_scale,
                       held_action)
from .leader import LeaderObservationNorm

__all__ = ["LeaderObservationNorm", "ErrorHistory", "FormationErrorFeature", "FollowerObservationNorm",
           "ResidualHold", "follower_obs_scale", "held_action"]
