"""Reusable TorchRL transforms: the paper's observation features, the residual hold, the leader's
formation-feasibility limit."""
from .feasibility import FeasibilityObservation, LeaderFeasibility
from .follower import (ErrorHistory, FollowerObservationNorm, FormationErrorFeature, ResidualHold, decision_steps,
                       follower_obs_scale, held_action)
from .leader import LeaderObservationNorm

__all__ = ["LeaderObservationNorm", "LeaderFeasibility", "FeasibilityObservation", "ErrorHistory",
           "FormationErrorFeature", "FollowerObservationNorm", "ResidualHold", "decision_steps",
           "follower_obs_scale", "held_action"]
