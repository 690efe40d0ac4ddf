"""Reusable TorchRL transforms: the paper's observation features, the residual hold, the leader's
formation-feasibility limit."""
from .feasibility import FeasibilityObservation, LeaderFeasibility
from .follower import (ErrorHistory, FollowerObservationNorm, FormationErrorFeature, GeneralFollowerObservation,
                       ResidualHold, decision_steps, follower_obs_scale, held_action)
from .leader import LeaderObservationNorm

__all__ = ["LeaderObservationNorm", "LeaderFeasibility", "FeasibilityObservation", "ErrorHistory",
           "FormationErrorFeature", "FollowerObservationNorm", "GeneralFollowerObservation", "ResidualHold", "decision_steps",
           "follower_obs_scale", "held_action"]
