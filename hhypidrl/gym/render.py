"""RGB frames of one world for ``render_mode="rgb_array"``: matplotlib drawn off-screen (no pyplot state)."""
from __future__ import annotations

import math

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon, Rectangle

from ..config import LeaderConfig, WorldConfig
from ..plotting.formation import COLORS


def body_corners(pose: np.ndarray, length: float, width: float) -> np.ndarray:
    """Corners ``[4, 2]`` of a ``length x width`` rectangle centred on ``pose = (x, y, theta)``, heading ``theta``."""
    x, y, th = (float(v) for v in pose)
    local = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * np.array([length / 2, width / 2])
    rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    return local @ rot.T + np.array([x, y])


class ArenaRenderer:
    """The arena, the target, the leader's body and trail, and optionally ``n_followers`` followers with
    their desired slots, as an ``[size_px, size_px, 3]`` uint8 array. The figure is built once; each
    :meth:`frame` moves its artists and redraws."""

    def __init__(self, world: WorldConfig, leader: LeaderConfig, *, n_followers: int = 0,
                 follower_radius: float = 0.24, size_px: int = 400):
        self.leader = leader
        self.fig = Figure(figsize=(4, 4), dpi=size_px / 4)
        self.canvas = FigureCanvasAgg(self.fig)
        ax = self.fig.add_axes((0, 0, 1, 1))
        pad = 0.05 * max(world.width, world.height)
        ax.set_xlim(-pad, world.width + pad)
        ax.set_ylim(-pad, world.height + pad)
        ax.set_aspect("equal")
        ax.set_axis_off()
        ax.add_patch(Rectangle((0, 0), world.width, world.height, fill=False, lw=1.5, color="k"))
        self.target = ax.add_patch(Circle((0, 0), leader.target_radius, color="gold", alpha=0.8))
        self.trail, = ax.plot([], [], "-", color="grey", lw=1)
        self.body = ax.add_patch(Polygon(np.zeros((4, 2)), closed=True, color="k"))
        self.followers = [ax.add_patch(Circle((0, 0), follower_radius, color=COLORS[i % len(COLORS)]))
                          for i in range(n_followers)]
        self.slots = [ax.plot([], [], "x", color=COLORS[i % len(COLORS)], ms=6)[0] for i in range(n_followers)]

    def frame(self, leader_pose, target, trail, followers=None, slots=None) -> np.ndarray:
        """``leader_pose [3]``, ``target [2]``, ``trail [T, 2]`` (leader positions so far), and for the
        followers ``followers, slots [N, 2]``."""
        self.target.center = tuple(np.asarray(target, dtype=float))
        trail = np.asarray(trail, dtype=float).reshape(-1, 2)
        self.trail.set_data(trail[:, 0], trail[:, 1])
        self.body.set_xy(body_corners(np.asarray(leader_pose), self.leader.length, self.leader.body_width))
        for i, (circle, slot) in enumerate(zip(self.followers, self.slots)):
            circle.center = tuple(np.asarray(followers[i], dtype=float))
            slot.set_data([slots[i][0]], [slots[i][1]])
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()
