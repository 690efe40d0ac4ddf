"""The feedback gains' figures (``recipes/gains_study.py``, docs/gains.md): the error over a gain grid, and the paper
PD, deadbeat P and the shipped residual per hierarchy and condition."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from . import log_error_axes, save_figure  # noqa: E402


def fig_gain_grid(rows: list[dict], path) -> Path:
    """One panel per (formation, setting): AvgPosErr [m] (log) against ``K_p``, one line per ``K_d``.

    ``rows``: dicts with ``formation``, ``hierarchy``, ``condition``, ``kp``, ``kd``, ``avg_pos_err``."""
    keys = list(dict.fromkeys((r["formation"], r["hierarchy"], r["condition"]) for r in rows))
    fig, axes = plt.subplots(1, len(keys), figsize=(4.6 * len(keys), 4.0), squeeze=False)
    for ax, key in zip(axes[0], keys):
        mine = [r for r in rows if (r["formation"], r["hierarchy"], r["condition"]) == key]
        for kd in sorted({r["kd"] for r in mine}):
            pts = sorted((r["kp"], r["avg_pos_err"]) for r in mine if r["kd"] == kd)
            ax.plot(*zip(*pts), marker="o", label=f"K_d = {kd:g}")
        log_error_axes(ax, "K_p [1/s]", ", ".join(key))
    axes[0][-1].legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)


def fig_gain_test(cells: list[dict], path, controllers: tuple[str, ...]) -> Path:
    """One panel per formation: AvgPosErr [m] (log bars, 95 % intervals) of each controller per cell, the certified
    floor as a black tick where measured.

    ``cells``: dicts with ``formation``, ``hierarchy``, ``condition`` and, per controller, a summary with
    ``avg_pos_err`` and ``avg_pos_err_ci95``; optionally ``floor`` with ``lower``."""
    formations = list(dict.fromkeys(c["formation"] for c in cells))
    fig, axes = plt.subplots(len(formations), 1, figsize=(11.0, 3.8 * len(formations)), squeeze=False)
    width = 0.8 / len(controllers)
    for ax, formation in zip(axes[:, 0], formations):
        mine = [c for c in cells if c["formation"] == formation]
        x = np.arange(len(mine))
        for k, name in enumerate(controllers):
            vals = [c[name]["avg_pos_err"] for c in mine]
            ax.bar(x + (k - (len(controllers) - 1) / 2) * width, vals, width,
                   yerr=[c[name]["avg_pos_err_ci95"] for c in mine], capsize=2,
                   label="HM-DRL (shipped residual)" if name == "hm-drl" else name)
        for i, c in enumerate(mine):
            if c.get("floor"):
                ax.plot([i - 0.4, i + 0.4], [c["floor"]["lower"]] * 2, color="black", lw=2,
                        label="certified floor" if i == 0 or not any(m.get("floor") for m in mine[:i]) else None)
        ax.set_xticks(x, [f"{c['hierarchy']}\n{c['condition']}" for c in mine], fontsize=8)
        log_error_axes(ax, "", formation)
    axes[0][0].legend(fontsize=8, ncol=4)
    fig.tight_layout()
    return save_figure(fig, path)
