"""Reusable TorchRL transforms for the paper's observation features."""
from .follower import ErrorHistory, FollowerObservationNorm, FormationErrorFeature, follower_obs_scale
from .leader import LeaderObservationNorm

__all__ = ["LeaderObservationNorm", "ErrorHistory", "FormationErrorFeature", "FollowerObservationNorm",
           "follower_obs_scale"]
