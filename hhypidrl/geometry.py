"""Angle wrapping, planar rotations and the world's bounds: the one place each is done."""
from __future__ import annotations

import math

import torch


def wrap_angle(angle: torch.Tensor) -> torch.Tensor:
    """Wrap angles to ``[-pi, pi)`` (paper: ``(a + pi) mod 2pi - pi``)."""
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


def rotate(vec: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rotate 2-vectors ``vec [..., 2]`` by ``angle [...]`` (counter-clockwise): ``R(angle) @ vec``."""
    c, s = torch.cos(angle), torch.sin(angle)
    x, y = vec[..., 0], vec[..., 1]
    return torch.stack((c * x - s * y, s * x + c * y), dim=-1)


def outside_world(x: torch.Tensor, y: torch.Tensor, width: float, height: float) -> torch.Tensor:
    """Where positions ``(x, y)`` lie outside the world ``[0, width] x [0, height]`` (its edges count as inside)."""
    return (x < 0) | (x > width) | (y < 0) | (y > height)


def world_to_local(vec_world: torch.Tensor, heading: torch.Tensor) -> torch.Tensor:
    """Express world-frame vectors in a frame rotated by ``heading``: ``R(heading)^T @ vec``."""
    return rotate(vec_world, -heading)
