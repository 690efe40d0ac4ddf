"""The radio link's figures (issue 20): the formation's error against the leader message's delay and noise, one
line per controller stack."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from . import log_error_axes, save_figure  # noqa: E402

SWEEP_AXES = {"leader_delay": "leader message delay k [steps]", "leader_pos_noise": "leader pose noise σ [m]"}


def fig_link_sweep(rows: list[dict], path, formations: list[str]) -> Path:
    """AvgPosErr [m] (log) against each swept link parameter (a row of panels per parameter, a column per
    formation), one line per controller stack.

    ``rows`` (``recipes/delay_sweep.py``): dicts with ``formation``, ``axis`` (a key of :data:`SWEEP_AXES`),
    ``value``, ``stack`` (the line's label) and ``avg_pos_err``."""
    axes_present = [a for a in SWEEP_AXES if any(r["axis"] == a for r in rows)]
    stacks = list(dict.fromkeys(r["stack"] for r in rows))
    fig, axes = plt.subplots(len(axes_present), len(formations), figsize=(6.0 * len(formations),
                                                                          4.2 * len(axes_present)), squeeze=False)
    markers = "osD^v<>"
    for i, axis in enumerate(axes_present):
        for j, formation in enumerate(formations):
            ax = axes[i][j]
            for k, stack in enumerate(stacks):
                pts = sorted((r["value"], r["avg_pos_err"]) for r in rows
                             if r["axis"] == axis and r["formation"] == formation and r["stack"] == stack)
                if pts:
                    ax.plot(*zip(*pts), marker=markers[k % len(markers)], label=stack)
            log_error_axes(ax, SWEEP_AXES[axis], formation)
    axes[0][-1].legend(fontsize=8, loc="best")
    fig.tight_layout()
    return save_figure(fig, path, dpi=120)
