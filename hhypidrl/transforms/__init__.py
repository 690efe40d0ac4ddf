"""Reusable TorchRL transforms for the paper's observation features."""
from .leader import LeaderObservationNorm

__all__ = ["LeaderObservationNorm"]
