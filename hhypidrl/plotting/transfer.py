"""The formation-transfer figure (``recipes/formation_transfer.py``, issue 21): per formation, each controller's paired
difference from FF + PD with its 95 % interval, and the leader's success."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from . import save_figure  # noqa: E402

STYLE = {"deadbeat": ("tab:orange", "deadbeat FF + P"), "specialist": ("tab:green", "specialist residual"),
         "triangle residual": ("tab:red", "triangle's residual deployed"), "general": ("tab:purple", "general residual")}


def fig_formation_transfer(rows: list[dict], path) -> Path:
    """Top: AvgPosErr of each controller minus FF + PD (paired, 95 % intervals) per formation; below zero is better.
    Bottom: the leader's success per formation, with the 99.5 % target.

    ``rows``: dicts with ``formation``, ``n``, ``ff+pd`` (a summary with ``reached_rate``) and, per controller of
    :data:`STYLE` present, a summary with ``paired_vs_ff_pd["avg_pos_err"] = [mean, half-width]``."""
    x = np.arange(len(rows))
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(max(8.0, 0.42 * len(rows) + 3), 7.0), sharex=True,
                                      gridspec_kw={"height_ratios": [3, 1]})
    present = [c for c in STYLE if any(c in r for r in rows)]
    width = 0.8 / max(1, len(present))
    for k, c in enumerate(present):
        idx = [i for i, r in enumerate(rows) if c in r]
        mean = [rows[i][c]["paired_vs_ff_pd"]["avg_pos_err"][0] for i in idx]
        half = [rows[i][c]["paired_vs_ff_pd"]["avg_pos_err"][1] for i in idx]
        color, label = STYLE[c]
        top.errorbar(np.array(idx) + (k - (len(present) - 1) / 2) * width, mean, yerr=half, fmt="o", ms=4,
                     capsize=2, color=color, label=label)
    top.axhline(0.0, color="black", lw=0.8)
    top.set_ylabel("AvgPosErr − FF + PD [m] (paired)")
    top.set_title("each controller against FF + PD on the same episodes (below 0: better)")
    top.grid(True, alpha=0.3)
    top.legend(fontsize=8)
    bottom.bar(x, [100 * r["ff+pd"]["reached_rate"] for r in rows], color="tab:blue")
    bottom.axhline(99.5, color="red", lw=1, ls="--", label="99.5 % target")
    bottom.set_ylim(min(90.0, min(100 * r["ff+pd"]["reached_rate"] for r in rows) - 2), 100.5)
    bottom.set_ylabel("leader success [%]")
    bottom.legend(fontsize=8, loc="lower right")
    bottom.set_xticks(x, [f"{r['formation']} (N={r['n']})" for r in rows], rotation=60, ha="right", fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)


def fig_general_validation(evals: list[dict], path) -> Path:
    """The formation-general residual's validation over training: per validation formation, its AvgPosErr minus
    FF + PD's on the same episodes (``GeneralFollowerTrainer``'s ``<formation>/diff_vs_ff_pd``), and their mean."""
    fig, ax = plt.subplots(figsize=(8.0, 4.5))
    if evals:
        frames = np.array([e["frames"] for e in evals]) / 1e6
        keys = sorted({k for e in evals for k in e["summary"] if k.endswith("/diff_vs_ff_pd")})
        for key in keys:
            ax.plot(frames, [e["summary"].get(key, np.nan) for e in evals], lw=1, alpha=0.7,
                    label=key.split("/")[0].replace("_", " "))
        ax.plot(frames, [e["summary"]["mean_diff_vs_ff_pd"] for e in evals], color="black", lw=2, label="mean")
    ax.axhline(0.0, color="grey", lw=0.8)
    ax.set_xlabel("follower transitions [millions]")
    ax.set_ylabel("AvgPosErr − FF + PD [m] (validation)")
    ax.set_title("formation-general residual: validation against FF + PD (below 0: better)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    return save_figure(fig, path)
