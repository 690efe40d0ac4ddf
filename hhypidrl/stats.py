"""Summary statistics with 95 % intervals, shared by every evaluation."""
from __future__ import annotations

import math

import torch

Z95 = 1.959963984540054


def t_quantile(p: float, df: int) -> float:
    """Quantile of Student's t with ``df`` degrees of freedom (``0.5 < p < 1``), by bisection on its CDF.

    The CDF is the integral of the density from 0, by Simpson's rule on 4 001 points after the substitution
    ``t = tan(u)`` (bounded integrand); accurate to ≈ 1e-9, enough for interval half-widths.
    """
    if not 0.5 < p < 1.0:
        raise ValueError(f"t_quantile: p must be in (0.5, 1), got {p}")
    if df < 1:
        raise ValueError(f"t_quantile: df must be >= 1, got {df}")
    log_c = math.lgamma((df + 1) / 2) - math.lgamma(df / 2) - 0.5 * math.log(df * math.pi)

    def cdf_above_half(x: float) -> float:
        u = torch.linspace(0.0, math.atan(x), 4001, dtype=torch.float64)
        t = torch.tan(u)
        f = torch.exp(log_c - (df + 1) / 2 * torch.log1p(t * t / df)) * (1 + t * t)
        w = torch.ones_like(u)
        w[1:-1:2], w[2:-1:2] = 4.0, 2.0
        return float((w * f).sum() * (u[1] - u[0]) / 3)

    lo, hi = 0.0, 1.0
    while cdf_above_half(hi) < p - 0.5:
        lo, hi = hi, 2 * hi
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if cdf_above_half(mid) < p - 0.5 else (lo, mid)
    return (lo + hi) / 2


def mean_ci(values, dist: str = "normal") -> tuple[float, float]:
    """Mean and half-width of its 95 % interval, ``q s / sqrt(n)``.

    ``dist="normal"`` (``q = 1.96``) for many samples (test episodes); ``dist="t"`` (Student's ``q`` with
    ``n - 1`` degrees of freedom: 4.30 for 3 values) for a few, e.g. means over training seeds.
    """
    if dist not in ("normal", "t"):
        raise ValueError(f"mean_ci: dist must be 'normal' or 't', got {dist!r}")
    x = torch.as_tensor(values, dtype=torch.float64).flatten()
    if x.numel() == 0:
        raise ValueError("mean_ci needs at least one value")
    if x.numel() == 1:
        return float(x[0]), float("nan")
    q = Z95 if dist == "normal" else t_quantile(0.975, x.numel() - 1)
    return float(x.mean()), float(q * x.std(unbiased=True) / math.sqrt(x.numel()))


def welch_difference(a, b) -> tuple[float, float]:
    """Difference of means ``mean(a) - mean(b)`` of two independent samples and the half-width of its 95 % Welch
    interval (Welch–Satterthwaite degrees of freedom, rounded down: conservative), e.g. two learners over seeds."""
    x, y = torch.as_tensor(a, dtype=torch.float64).flatten(), torch.as_tensor(b, dtype=torch.float64).flatten()
    if x.numel() < 2 or y.numel() < 2:
        raise ValueError("welch_difference needs at least two values in each sample")
    va, vb = x.var(unbiased=True) / x.numel(), y.var(unbiased=True) / y.numel()
    se = math.sqrt(float(va + vb))
    if se == 0.0:
        return float(x.mean() - y.mean()), 0.0
    df = float((va + vb) ** 2 / (va ** 2 / (x.numel() - 1) + vb ** 2 / (y.numel() - 1)))
    return float(x.mean() - y.mean()), t_quantile(0.975, max(1, int(df))) * se


def proportion_ci(successes: int, n: int) -> tuple[float, float, float]:
    """Rate and its Wilson 95 % interval ``(rate, low, high)``: sensible also at 0 % and 100 %."""
    if n <= 0:
        raise ValueError("proportion_ci needs n >= 1")
    p = successes / n
    denom = 1 + Z95 ** 2 / n
    centre = (p + Z95 ** 2 / (2 * n)) / denom
    half = Z95 * math.sqrt(p * (1 - p) / n + Z95 ** 2 / (4 * n * n)) / denom
    return p, max(0.0, centre - half), min(1.0, centre + half)
