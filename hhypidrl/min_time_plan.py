"""Whole-episode plans for a min-time leader: a beam search over its move grid, guided by the table (issue 19).

The greedy policy of the min-time table (:class:`~hhypidrl.agents.min_time_leader.MinTimeLeader`) picks, each step,
the move with the fewest steps left by an interpolated value, so the smear of the interpolation costs it steps, and
the table knows no walls. Here the leader searches instead. The leader's step on its grid is exact (the env's Euler
step: the pose moves along the old heading at the new speed, then turns by the move's ``omega' dt``), so a path of
grid moves found here is the path the env drives. From a start, each level expands every kept node by its feasible
moves, drops those that leave the world (``margin`` inside it) and, with ``backups``
(:mod:`hhypidrl.wall_shield`), those after which no backup stays inside (except within two top-speed steps of the
target), merges nodes in the same grid state and cell of ``(x, y, theta)``, and keeps the ``width`` with the fewest
steps left by the table. The first level with a node inside the target radius gives the plan. The greedy lineage
(each level's kept node that the greedy policy of the same pruning would reach) is always kept, so a plan is never
longer than that policy on the grid. Pure tensor functions, batched over episodes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .geometry import wrap_angle
from .min_time import MinTimeTable
from .wall_shield import BackupSupport, backup_clearance


@dataclass(frozen=True)
class BeamPlan:
    """``moves [B, T]``: each step's move (an index into the grid's moves), ``-1`` after the end; ``steps [B]``: the
    plan's length, ``-1`` where no plan reached the target within ``T`` steps."""

    moves: torch.Tensor
    steps: torch.Tensor


def grid_step(grid, s: torch.Tensor, k: torch.Tensor, x: torch.Tensor, y: torch.Tensor, theta: torch.Tensor,
              dt: float) -> tuple[torch.Tensor, ...]:
    """Move ``k`` from grid states ``s`` at poses ``(x, y, theta)`` (all broadcast), as the env's Euler step: the
    pose moves along the old heading at the new speed, then turns. Returns ``(s', x', y', theta')``, theta unwrapped."""
    v1 = grid.new_speed[s, k]
    return grid.successor[s, k], x + v1 * dt * torch.cos(theta), y + v1 * dt * torch.sin(theta), theta + grid.turn[s, k]


def _steps_left(table: MinTimeTable, s, x, y, theta, tx, ty) -> torch.Tensor:
    """The table's steps left at grid states ``s`` and poses ``(x, y, theta)`` toward targets ``(tx, ty)``."""
    dx, dy = tx - x, ty - y
    return table.lookup(table.row_of[s].clamp_min(0), torch.hypot(dx, dy).float(),
                        wrap_angle(torch.atan2(dy, dx) - theta).float())


def _safe(backups: BackupSupport, s, x, y, theta, width: float, height: float, margin: float) -> torch.Tensor:
    """Where some backup from states ``s`` at poses ``(x, y, theta)`` keeps ``margin`` inside the world; a backup
    whose whole path lies within the distance to the nearest edge needs no lookup."""
    edge = torch.minimum(torch.minimum(x, width - x), torch.minimum(y, height - y)) - margin
    easy = (backups.reach[s].double() <= edge[:, None]).any(-1)
    out = easy.clone()
    hard = (~easy).nonzero().view(-1)
    if hard.numel():
        clear = backup_clearance(backups, s[hard], x[hard].float(), y[hard].float(), theta[hard].float(), width,
                                 height).amax(-1)
        out[hard] = clear >= margin
    return out


def beam_plan(table: MinTimeTable, state: torch.Tensor, x: torch.Tensor, y: torch.Tensor, theta: torch.Tensor,
              target: torch.Tensor, *, width: int, max_steps: int, world_width: float, world_height: float,
              margin: float = 0.0, backups: BackupSupport | None = None, position_cell: float = 0.2,
              heading_cell: float = 0.05, top_speed: float = 3.0, max_nodes: int = 32768) -> BeamPlan:
    """Plans (module docstring) from grid states ``state [B]`` at poses ``(x, y, theta) [B]`` to ``target [B, 2]``
    (searched in float64), at most ``max_steps`` steps, keeping ``width`` nodes a level per episode; episodes are
    searched ``max_nodes // width`` at a time."""
    B = state.numel()
    moves = torch.full((B, max_steps), -1, dtype=torch.long)
    steps = torch.full((B,), -1, dtype=torch.long)
    per = max(1, min(max_nodes // width, 2 ** 62 // _cells(table.grid.successor.shape[0], world_width, world_height,
                                                           position_cell, heading_cell)))
    for a in range(0, B, per):
        b = min(a + per, B)
        moves[a:b], steps[a:b] = _search(table, state[a:b].long(), x[a:b].double(), y[a:b].double(),
                                         theta[a:b].double(), target[a:b].double(), width, max_steps, world_width,
                                         world_height, margin, backups, position_cell, heading_cell, top_speed)
    return BeamPlan(moves, steps)


def _cells(S: int, W: float, H: float, position_cell: float, heading_cell: float) -> int:
    """How many merge cells one episode has: grid states x ``(x, y)`` cells (a margin of one each way) x headings."""
    return S * (math.ceil(W / position_cell) + 3) * (math.ceil(H / position_cell) + 3) * \
        (math.ceil(2 * math.pi / heading_cell) + 2)


def _cell(s, x, y, theta, W, H, position_cell, heading_cell) -> torch.Tensor:
    """Each node's merge cell within its episode: its grid state and ``(x, y, theta)`` rounded to the cells."""
    nx, ny = math.ceil(W / position_cell) + 3, math.ceil(H / position_cell) + 3
    nth = math.ceil(2 * math.pi / heading_cell) + 2
    ix = (torch.round(x / position_cell).long() + 1).clamp(0, nx - 1)
    iy = (torch.round(y / position_cell).long() + 1).clamp(0, ny - 1)
    ith = torch.round((theta + math.pi) / heading_cell).long().clamp(0, nth - 1)
    return ((s * nx + ix) * ny + iy) * nth + ith


def first_per(group: torch.Tensor, mask: torch.Tensor, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The groups (of ``n``) with some ``mask``ed entry, and the first such entry's index in each."""
    i = mask.nonzero().view(-1)
    first = torch.full((n,), i.numel(), dtype=torch.long).scatter_reduce_(0, group[i], torch.arange(i.numel()),
                                                                          "amin")
    groups = (first < i.numel()).nonzero().view(-1)
    return groups, i[first[groups]]


def _search(table, s, x, y, theta, target, width, max_steps, W, H, margin, backups, position_cell, heading_cell,
            top_speed):
    """:func:`beam_plan` for one batch of episodes: ``(moves [B, max_steps], steps [B])``."""
    g, r, dt = table.grid, table.target_radius, table.dt
    B, S, K = s.numel(), g.successor.shape[0], g.successor.shape[1]
    tx, ty = target[:, 0], target[:, 1]
    ep, greedy = torch.arange(B), torch.ones(B, dtype=torch.bool)
    levels = []                                                  # per level: (parent index, move) of its nodes
    fin_depth = torch.full((B,), -1, dtype=torch.long)
    fin_parent, fin_move = torch.zeros(B, dtype=torch.long), torch.zeros(B, dtype=torch.long)
    near = r + 2 * top_speed * dt
    for depth in range(1, max_steps + 1):
        if ep.numel() == 0:
            break
        s1, x1, y1, th1 = grid_step(g, s[:, None], torch.arange(K)[None], x[:, None], y[:, None], theta[:, None], dt)
        th1 = wrap_angle(th1)
        ok = g.feasible[s] & (x1 >= margin) & (x1 <= W - margin) & (y1 >= margin) & (y1 <= H - margin)
        n_i, k_i = ok.nonzero(as_tuple=True)
        c_ep, c_s, c_x, c_y, c_th = ep[n_i], s1[n_i, k_i], x1[n_i, k_i], y1[n_i, k_i], th1[n_i, k_i]
        dist = torch.hypot(c_x - tx[c_ep], c_y - ty[c_ep])
        eps, j = first_per(c_ep, dist < r, B)
        fin_depth[eps], fin_parent[eps], fin_move[eps] = depth, n_i[j], k_i[j]
        live = fin_depth[c_ep] < 0
        if backups is not None:
            idx = (live & (dist >= near)).nonzero().view(-1)
            if idx.numel():
                live[idx] = _safe(backups, c_s[idx], c_x[idx], c_y[idx], c_th[idx], W, H, margin)
        keep = live.nonzero().view(-1)
        n_i, k_i, c_ep, c_s, c_x, c_y, c_th = (t[keep] for t in (n_i, k_i, c_ep, c_s, c_x, c_y, c_th))
        h = _steps_left(table, c_s, c_x, c_y, c_th, tx[c_ep], ty[c_ep])
        lineage = greedy[n_i]
        best = torch.full((B,), math.inf).scatter_reduce_(0, c_ep, torch.where(lineage, h, math.inf), "amin")
        _, j = first_per(c_ep, lineage & (h == best[c_ep]), B)
        rank = h.clone()
        rank[j] = -math.inf                                      # the greedy lineage's child is always kept
        cell = c_ep * _cells(S, W, H, position_cell, heading_cell) + _cell(c_s, c_x, c_y, c_th, W, H, position_cell,
                                                                          heading_cell)
        order = torch.argsort(rank, stable=True)
        order = order[torch.argsort(cell[order], stable=True)]
        lead = torch.ones(order.numel(), dtype=torch.bool)
        lead[1:] = cell[order][1:] != cell[order][:-1]           # the best node of each cell
        order = order[lead]
        order = order[torch.argsort(rank[order], stable=True)]
        order = order[torch.argsort(c_ep[order], stable=True)]
        e = c_ep[order]
        start = torch.zeros(B, dtype=torch.long).scatter_reduce_(0, e, torch.arange(e.numel()), "amin",
                                                                 include_self=False)
        order = order[torch.arange(e.numel()) - start[e] < width]
        levels.append((n_i[order], k_i[order]))
        greedy = torch.zeros(order.numel(), dtype=torch.bool)
        greedy[torch.isin(order, j)] = True
        ep, s, x, y, theta = c_ep[order], c_s[order], c_x[order], c_y[order], c_th[order]
    moves = torch.full((B, max_steps), -1, dtype=torch.long)
    for b in (fin_depth > 0).nonzero().view(-1).tolist():
        d = int(fin_depth[b])
        moves[b, d - 1], node = fin_move[b], int(fin_parent[b])
        for level in range(d - 2, -1, -1):
            parent, move = levels[level]
            moves[b, level], node = move[node], int(parent[node])
    return moves, fin_depth
