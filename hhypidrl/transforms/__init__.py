"""Reusable TorchRL transforms for the paper's observation features."""
from .leader import LeaderObservationNorm

__all__ = ["LeaderObservationNorm"]
from .follower import ErrorHistory, FollowerObservationNorm, FormationErrorFeature, follower_obs_scale

__all__ += ["ErrorHistory", "FormationErrorFeature", "FollowerObservationNorm", "follower_obs_scale"]
