"""Formation figures: one episode's trajectories (leader, followers, desired slots) and its GIF."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from . import save_figure  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.animation import FuncAnimation, PillowWriter  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive")


def _np(traj: dict) -> dict:
    return {k: np.asarray(v.detach().cpu() if hasattr(v, "detach") else v) for k, v in traj.items()}


def _axes(ax, traj, world_size):
    ax.set_xlim(0, world_size[0])
    ax.set_ylim(0, world_size[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.plot(*traj["target"], marker="*", ms=14, color="gold", mec="k", ls="", label="target")
    ax.add_patch(Circle(traj["target"], 0.5, fill=False, ls="--", color="k", lw=0.8))


def draw_formation(ax, traj: dict, *, world_size=(20.0, 20.0), every: int = 10) -> None:
    """Leader path, follower paths and desired slots every ``every`` steps, on one axis.

    ``traj``: ``leader_pose [T+1, 3]``, ``positions``/``desired [T+1, N, 2]``, ``target [2]``.
    """
    t = _np(traj)
    _axes(ax, t, world_size)
    ax.plot(t["leader_pose"][:, 0], t["leader_pose"][:, 1], "k-", lw=2, label="leader")
    for i in range(t["positions"].shape[1]):
        c = COLORS[i % len(COLORS)]
        ax.plot(t["positions"][:, i, 0], t["positions"][:, i, 1], "-", color=c, lw=1.2, label=f"F{i}")
        ax.plot(t["desired"][::every, i, 0], t["desired"][::every, i, 1], "o", mfc="none", color=c, ms=5)
    for k in range(0, len(t["leader_pose"]), every):
        ring = np.concatenate((t["leader_pose"][k:k + 1, :2], t["desired"][k]), 0)
        ax.plot(ring[:, 0], ring[:, 1], ":", color="grey", lw=0.6)
    ax.plot([], [], "o", mfc="none", color="grey", label="desired slots")


def fig_formation_trajectory(traj: dict, path, *, title: str = "", world_size=(20.0, 20.0), every: int = 10) -> Path:
    """One episode's formation (see :func:`draw_formation`) as a PNG."""
    fig, ax = plt.subplots(figsize=(6, 6))
    draw_formation(ax, traj, world_size=world_size, every=every)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title)
    return save_figure(fig, path, dpi=120)


def fig_formations_side_by_side(trajs: dict, path, *, title: str = "", world_size=(20.0, 20.0),
                                every: int = 10) -> Path:
    """Several controllers' episodes (``{panel title: traj}``, see :func:`draw_formation`) side by side, one PNG."""
    fig, axes = plt.subplots(1, len(trajs), figsize=(5.2 * len(trajs), 5.4), squeeze=False)
    for ax, (name, traj) in zip(axes[0], trajs.items()):
        draw_formation(ax, traj, world_size=world_size, every=every)
        ax.set_title(name, fontsize=9)
    axes[0][0].legend(loc="best", fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


def animate_formation(traj: dict, path, *, title: str = "", world_size=(20.0, 20.0), fps: int = 10,
                      follower_radius: float = 0.24) -> Path:
    """GIF of one episode (matplotlib ``PillowWriter``): robots, trails and desired slots per step."""
    return animate_formations({title: traj}, path, world_size=world_size, fps=fps, follower_radius=follower_radius)


def animate_formations(trajs: dict, path, *, world_size=(20.0, 20.0), fps: int = 10,
                       follower_radius: float = 0.24) -> Path:
    """GIF of episodes side by side (``{panel title: traj}``; the shorter ones hold their last frame)."""
    ts = {name: _np(traj) for name, traj in trajs.items()}
    fig, axes = plt.subplots(1, len(ts), figsize=(5 * len(ts), 5), squeeze=False)
    artists = []
    for ax, (name, t) in zip(axes[0], ts.items()):
        n = t["positions"].shape[1]
        _axes(ax, t, world_size)
        ax.set_title(name, fontsize=9 if len(ts) > 1 else None)
        lead_trail, = ax.plot([], [], "k-", lw=1.5)
        lead_dot, = ax.plot([], [], "ks", ms=8)
        trails = [ax.plot([], [], "-", color=COLORS[i % len(COLORS)], lw=1)[0] for i in range(n)]
        slots = [ax.plot([], [], "x", color=COLORS[i % len(COLORS)], ms=7)[0] for i in range(n)]
        bodies = [ax.add_patch(Circle((0, 0), follower_radius, color=COLORS[i % len(COLORS)], alpha=0.7))
                  for i in range(n)]
        artists.append((t, lead_trail, lead_dot, trails, slots, bodies))

    def draw(frame):
        out = []
        for t, lead_trail, lead_dot, trails, slots, bodies in artists:
            k = min(frame, len(t["leader_pose"]) - 1)
            lead_trail.set_data(t["leader_pose"][:k + 1, 0], t["leader_pose"][:k + 1, 1])
            lead_dot.set_data([t["leader_pose"][k, 0]], [t["leader_pose"][k, 1]])
            for i in range(len(trails)):
                trails[i].set_data(t["positions"][:k + 1, i, 0], t["positions"][:k + 1, i, 1])
                slots[i].set_data([t["desired"][k, i, 0]], [t["desired"][k, i, 1]])
                bodies[i].center = tuple(t["positions"][k, i])
            out += [lead_trail, lead_dot, *trails, *slots, *bodies]
        return out

    frames = max(len(t["leader_pose"]) for t in ts.values())
    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    anim.save(path, writer=PillowWriter(fps=fps))
    plt.close(fig)
    return path
