"""Summary statistics with 95 % intervals, shared by every evaluation."""
from __future__ import annotations

import math

import torch

Z95 = 1.959963984540054


def mean_ci(values) -> tuple[float, float]:
    """Mean and half-width of its normal-approximation 95 % interval (``1.96 s / sqrt(n)``)."""
    x = torch.as_tensor(values, dtype=torch.float64).flatten()
    if x.numel() == 0:
        raise ValueError("mean_ci needs at least one value")
    if x.numel() == 1:
        return float(x[0]), float("nan")
    return float(x.mean()), float(Z95 * x.std(unbiased=True) / math.sqrt(x.numel()))


def proportion_ci(successes: int, n: int) -> tuple[float, float, float]:
    """Rate and its Wilson 95 % interval ``(rate, low, high)``: sensible also at 0 % and 100 %."""
    if n <= 0:
        raise ValueError("proportion_ci needs n >= 1")
    p = successes / n
    denom = 1 + Z95 ** 2 / n
    centre = (p + Z95 ** 2 / (2 * n)) / denom
    half = Z95 * math.sqrt(p * (1 - p) / n + Z95 ** 2 / (4 * n * n)) / denom
    return p, max(0.0, centre - half), min(1.0, centre + half)
