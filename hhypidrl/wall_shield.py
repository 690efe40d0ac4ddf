"""Which of a min-time leader's moves keep it in the world: a shield of backup manoeuvres (issue 19).

The min-time table (:mod:`hhypidrl.min_time`) knows no walls, so near an edge its fastest turn can cross one. A move
is *safe* here when, after it, some fixed backup manoeuvre keeps the leader inside the world forever: from a
:class:`~hhypidrl.leader_relaxation.MoveGrid` state, settle in the fewest feasible moves into a steady circle (the
sharpest turn the slot limit lets the leader hold, at one of a few speeds, on one side), then hold it. Every move of a
backup is feasible under the slot limit the grid was built for, and the backup from the state a backup move leads to
is the rest of the same backup, so a leader that takes only safe moves always has one left (up to the snap to the
grid): the set of states whose backup fits is invariant.

The backup's path depends on its start state alone, in the leader's frame: positions ``p_k`` for the transient, then
the discrete steady circle (centre ``c``, radius ``rho``). The world is convex, so the path stays inside exactly when
its extent along each wall's normal does; those extents are the path's support function ``h(u) = max_k u . p_k``
(with ``u . c + rho`` for the circle), kept on ``directions`` angles and looked up at the nearest one (off by at most
the path's reach times half a direction step, covered by ``margin``). Pure tensor functions; the leader that uses
them is :class:`~hhypidrl.agents.min_time_leader.MinTimeLeader` (``walls``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .leader_relaxation import MoveGrid

SIDES = (1.0, -1.0)              # left, right
WEIGHTS = (0.25, 1.0, 4.0)       # how much a backup weighs reaching its speed against reaching full lock


@dataclass(frozen=True)
class BackupSupport:
    """``support [S, M, directions]``: each grid state's ``M`` backups' support function in the leader's frame
    (``inf`` where that backup never settles), at angles ``2 pi j / directions``; ``reach [S, M]`` the largest
    distance from the start on each path (``inf`` where it never settles); ``moves [M, S]`` each backup's move from
    each state (``-1``: none) and ``steady [M]`` the state it ends circling in."""

    support: torch.Tensor
    reach: torch.Tensor
    moves: torch.Tensor
    steady: torch.Tensor

    @property
    def directions(self) -> int:
        return self.support.shape[-1]


def _backup_moves(grid: MoveGrid, steady: int, speed: float, lock: float, weight: float, reach_v: float,
                  reach_p: float) -> torch.Tensor:
    """``[S]``: each state's backup move (index into the grid's moves), ``-1`` where the backup never settles. The
    backup settles in the fewest moves (steps to ``steady`` by breadth-first search backwards over the feasible
    moves, then the hold); among the moves that keep to such a path it takes the one nearest ``(speed, lock)``,
    ``weight`` weighing the speed against the steering. A function of the state alone, so the backup from where a
    backup move leads is the rest of the same backup."""
    S, K = grid.successor.shape
    k_hold = (grid.successor[steady] == steady) & grid.feasible[steady]
    if not bool(k_hold.any()):
        return torch.full((S,), -1, dtype=torch.long)
    togo = torch.full((S,), -1, dtype=torch.long)
    togo[steady], level = 0, 0
    while True:
        done = togo >= 0
        nxt = ~done & (grid.feasible & done[grid.successor] & (togo[grid.successor] == level)).any(1)
        if not bool(nxt.any()):
            break
        level += 1
        togo[nxt] = level
    v1 = grid.speeds[grid.successor // grid.angles.numel()]
    p1 = grid.angles[grid.successor % grid.angles.numel()]
    cost = weight * ((v1 - speed) / reach_v).abs() + ((p1 - lock) / reach_p).abs()
    on_path = grid.feasible & (togo[grid.successor] == (togo - 1)[:, None]) & (togo[:, None] > 0)
    move = torch.where(on_path, cost, torch.full_like(cost, math.inf)).argmin(1)
    move[steady] = int(k_hold.nonzero()[0])
    return torch.where(togo >= 0, move, torch.full_like(move, -1))


def steady_circles(grid: MoveGrid, speeds: torch.Tensor) -> list[int]:
    """The grid states a backup may end in: for each of ``speeds`` (the grid speed nearest it) and each side, the
    sharpest steering angle whose hold (the same speed and angle again) is a feasible, turning move; a speed with no
    such angle on a side gives none there."""
    n_phi, out = grid.angles.numel(), []
    for speed in speeds.tolist():
        iv = int((grid.speeds - speed).abs().argmin())
        for side in SIDES:
            order = torch.argsort(-side * grid.angles)                        # sharpest toward the side first
            for ip in order.tolist():
                if side * float(grid.angles[ip]) <= 0:
                    break
                s = iv * n_phi + ip
                hold = (grid.successor[s] == s) & grid.feasible[s]
                if bool(hold.any()) and float(grid.turn[s, int(hold.nonzero()[0])]) != 0.0:
                    out.append(s)
                    break
    return sorted(set(out), key=out.index)


def backup_support(grid: MoveGrid, *, max_speed: float, max_accel: float, max_steer_rate: float, dt: float,
                   circle_speed: float, circles: int = 4, horizon: int = 120, directions: int = 720) -> BackupSupport:
    """The support of every grid state's backups (module docstring), rolled ``horizon`` steps in float64: one per
    steady circle of :func:`steady_circles` at ``circles`` speeds evenly from ``circle_speed`` to ``max_speed``, and
    per weight of :data:`WEIGHTS`. A backup counts only where it has settled into its circle by then."""
    S = grid.successor.shape[0]
    reach_v, reach_p = max_accel * dt, max_steer_rate * dt
    ang = 2 * math.pi * torch.arange(directions, dtype=torch.float64) / directions
    u = torch.stack((torch.cos(ang), torch.sin(ang)), -1)                     # [directions, 2]
    speeds = torch.linspace(circle_speed, max_speed, circles) if circles > 1 else torch.tensor([circle_speed])
    supports, reaches, moves, ends = [], [], [], []
    for steady in steady_circles(grid, speeds):
        v_c, p_c = float(grid.speeds[steady // grid.angles.numel()]), float(grid.angles[steady % grid.angles.numel()])
        for weight in WEIGHTS:
            move = _backup_moves(grid, steady, v_c, p_c, weight, reach_v, reach_p)
            moves.append(move)
            ends.append(steady)
            s = torch.arange(S)
            alive = torch.ones(S, dtype=torch.bool)
            pos, theta = torch.zeros(S, 2, dtype=torch.float64), torch.zeros(S, dtype=torch.float64)
            h = torch.zeros(S, directions, dtype=torch.float64)                 # the start itself
            reach = torch.zeros(S, dtype=torch.float64)
            for _ in range(horizon):
                k = move[s]
                alive &= k >= 0
                k = k.clamp_min(0)
                speed, turn = grid.new_speed[s, k], grid.turn[s, k]
                pos = pos + (speed * dt)[:, None] * torch.stack((torch.cos(theta), torch.sin(theta)), -1)
                theta = theta + turn
                s = grid.successor[s, k]
                h = torch.maximum(h, pos @ u.T)
                reach = torch.maximum(reach, pos.norm(dim=-1))
            settled = alive & (s == steady)
            k = int(move[steady])
            turn = float(grid.turn[steady, k])
            rho = v_c * dt / (2 * math.sin(abs(turn) / 2))
            lead = theta + math.copysign(math.pi / 2 - abs(turn) / 2, turn)
            centre = pos + rho * torch.stack((torch.cos(lead), torch.sin(lead)), -1)
            h = torch.maximum(h, centre @ u.T + rho)
            reach = torch.maximum(reach, centre.norm(dim=-1) + rho)
            supports.append(torch.where(settled[:, None], h, torch.full_like(h, math.inf)))
            reaches.append(torch.where(settled, reach, torch.full_like(reach, math.inf)))
    if not supports:
        return BackupSupport(torch.full((S, 1, directions), math.inf), torch.full((S, 1), math.inf),
                             torch.full((1, S), -1, dtype=torch.long), torch.full((1,), -1, dtype=torch.long))
    return BackupSupport(torch.stack(supports, 1).float(), torch.stack(reaches, 1).float(), torch.stack(moves),
                         torch.tensor(ends))


def _lookup(support: torch.Tensor, states: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """``support [S, M, n]`` at ``states [...]`` and angles ``angle [...]`` (nearest direction): ``[..., M]``."""
    n = support.shape[-1]
    j = torch.round(torch.remainder(angle, 2 * math.pi) * (n / (2 * math.pi))).long() % n
    return support[states, :, j]


def backup_clearance(backups: BackupSupport, states: torch.Tensor, x: torch.Tensor, y: torch.Tensor,
                     theta: torch.Tensor, width: float, height: float) -> torch.Tensor:
    """How far inside the world ``[0, width] x [0, height]`` each backup from grid ``states`` at poses ``(x, y,
    theta)`` (all ``[...]``) keeps the leader [m]: ``[..., M]``, negative where it leaves, ``-inf`` where it never
    settles. A body-frame point ``p`` lies in the world at ``(x, y) + R(theta) p``, whose x is ``x + u . p`` with
    ``u`` at angle ``-theta``; so the path's largest x is ``x + h(-theta)``, its smallest ``x - h(pi - theta)``, and
    likewise in y at ``pi / 2 - theta`` and ``-pi / 2 - theta``."""
    sup = backups.support
    x, y = x[..., None], y[..., None]
    inside = torch.stack((width - x - _lookup(sup, states, -theta), x - _lookup(sup, states, math.pi - theta),
                          height - y - _lookup(sup, states, math.pi / 2 - theta),
                          y - _lookup(sup, states, -math.pi / 2 - theta)), -1)
    return inside.amin(-1)


def hold_reaches_target(x: torch.Tensor, y: torch.Tensor, theta: torch.Tensor, speed: torch.Tensor, turn: torch.Tensor,
                        target: torch.Tensor, radius: float, width: float, height: float, margin: float, dt: float,
                        steps: int) -> torch.Tensor:
    """Where holding a move (the same ``speed`` and ``turn`` per step, Euler as the env) from poses ``(x, y, theta)``
    (all ``[...]``) brings the leader within ``radius`` of ``target [..., 2]`` within ``steps`` steps, every pose
    before that at least ``margin`` inside the world: ``[...]`` bool. The episode ends at the target, so such a move
    needs no backup."""
    j = torch.arange(steps, dtype=x.dtype, device=x.device)
    heading = theta[..., None] + turn[..., None] * j                            # before each held step
    px = x[..., None] + torch.cumsum(speed[..., None] * dt * torch.cos(heading), -1)
    py = y[..., None] + torch.cumsum(speed[..., None] * dt * torch.sin(heading), -1)
    near = torch.hypot(px - target[..., 0:1], py - target[..., 1:2]) < radius
    out = (px < margin) | (px > width - margin) | (py < margin) | (py > height - margin)
    first_near = torch.where(near, j, torch.full_like(j, steps)).amin(-1)
    first_out = torch.where(out, j, torch.full_like(j, steps)).amin(-1)
    return (first_near < steps) & (first_near <= first_out)
