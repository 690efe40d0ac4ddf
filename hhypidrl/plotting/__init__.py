"""Figures (matplotlib, Agg backend): one module per layer."""
from __future__ import annotations

from pathlib import Path


def save_figure(fig, path, dpi: int = 120) -> Path:
    """Write ``fig`` to ``path`` (its folder made), close it, return the path: the one way every figure is saved."""
    import matplotlib.pyplot as plt
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return path


def log_error_axes(ax, xlabel: str, title: str) -> None:
    """The AvgPosErr panel style shared by the sweep figures: log error axis, labels, grid."""
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("AvgPosErr [m]")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
