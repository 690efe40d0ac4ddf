"""A scripted leader that drives by the minimum-time table of :mod:`hhypidrl.min_time` (issue 19).

Every step it tries each move of the table's grid that is feasible under the table's slot limit from the current
state (snapped to the nearest grid state in the table), carries the target through the move exactly as the env's
Euler step does (:func:`hhypidrl.min_time.target_after_move`), and takes the move with the fewest steps left by the
table: the greedy policy of its value. Its steps, measured in the env under the env's own limit, bound from above what
the best leader can do on those episodes; where it is faster than a learned leader, the learned one leaves steps on
the table. The walls are not in the table: near them it can drive out of the world, unless ``walls`` shields it
(:mod:`hhypidrl.wall_shield`: only moves after which a backup manoeuvre keeps it inside). Like the edge escape it
reads only the normalised observation (with ``feasibility.observe``, whose first extra value is the steering angle),
so it drives wherever a learned leader does: the leader env, the formation env, the Gym wrapper.
"""
from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ..config import BeamPlanConfig, LeaderConfig, WallShieldConfig, WorldConfig
from ..geometry import outside_world, wrap_angle
from ..min_time import MinTimeTable, load_table_for, target_after_move
from ..min_time_plan import beam_plan, first_per, grid_step
from ..observations import leader_obs_scale, leader_raw_observation, leader_target
from ..wall_shield import backup_clearance, backup_support, hold_reaches_target


def _midpoints(values: torch.Tensor) -> torch.Tensor:
    """The cuts between sorted grid ``values`` (float32): ``bucketize`` on them gives the nearest value's index."""
    return ((values[1:] + values[:-1]) / 2).float()


PLAN_TOLERANCE = 1e-3   # [m, rad]: a pose this near its plan's is on it (the env steps in float32, the plan float64)
MAX_PLANS = 8192        # plans kept (the latest): each holds its poses, states and moves over max_steps


class MinTimeLeader(TensorDictModuleBase):
    """Greedy in ``table``'s steps left. Reads the normalised leader observation ``[B, >= 9]`` (the paper's 8 values,
    then ``phi / phi_max``) and writes ``"action" [B, 2]``. The state snaps to the nearest grid state in the table
    (those reachable from rest; nearest in steps of the leader's reach, ``a_max dt`` and the steer rate's ``dt``):
    after an edge escape's full-lock turn the leader can be where no feasible chain from rest goes. Where that state
    has no feasible move at all, it holds speed and steering.

    ``lookahead = 2`` scores each move by the best feasible move after it (``2 + V`` two moves on, ``1`` for a move
    that reaches the target, ``1 + V`` where no second move is feasible) instead of ``1 + V`` after it: the table's
    interpolation smears ``V``, and one more exact move leaves less of the choice to it, at ``K`` times the lookups.

    ``walls`` (a :class:`~hhypidrl.config.WallShieldConfig`) keeps the choice to the moves after which some backup
    of :mod:`hhypidrl.wall_shield` stays inside the world, where any does; ``None`` (the default) drives as without
    walls.

    ``beam`` (a :class:`~hhypidrl.config.BeamPlanConfig`) plans each episode at its first step
    (:func:`hhypidrl.min_time_plan.beam_plan`, within the shield's margin and pruned by its backups where ``walls``
    is given) and drives the plan where it is shorter than this policy's own steps on the same grid (rolled out from
    the same start). A plan is kept per target, and a row drives it wherever its state lies on it (within
    :data:`PLAN_TOLERANCE`), so the leader stays a function of its observation: any batch, any order, the same
    episodes again. Every new target is planned; with ``beam.replan = False`` only those of the first call (the
    evaluators' first episodes), and new episodes then need :meth:`reset_plans` or a new leader."""

    def __init__(self, table: MinTimeTable, *, robot: LeaderConfig | None = None, world: WorldConfig | None = None,
                 lookahead: int = 1, walls: WallShieldConfig | None = None, beam: BeamPlanConfig | None = None,
                 in_key="observation", out_key="action"):
        super().__init__()
        if lookahead not in (1, 2):
            raise ValueError(f"lookahead must be 1 or 2 moves, got {lookahead!r}")
        if walls is not None and not isinstance(walls, WallShieldConfig):
            raise TypeError(f"walls must be a WallShieldConfig or None, got {type(walls).__name__}")
        if beam is not None and not isinstance(beam, BeamPlanConfig):
            raise TypeError(f"beam must be a BeamPlanConfig or None, got {type(beam).__name__}")
        self.lookahead, self.walls, self.beam = lookahead, walls, beam
        self._plans, self._planned_once, self.plans_made, self.plans_used = None, False, 0, 0
        self.table, self.robot, self.world = table, robot or LeaderConfig(), world or WorldConfig()
        g = table.grid
        self.n_phi = g.angles.numel()
        self.speed_cuts, self.angle_cuts = _midpoints(g.speeds), _midpoints(g.angles)
        v, phi = g.speeds.repeat_interleave(self.n_phi), g.angles.repeat(g.speeds.numel())
        kept = table.states
        gap = ((v[:, None] - v[kept]) / (self.robot.max_accel * self.world.dt)) ** 2 + \
            ((phi[:, None] - phi[kept]) / (self.robot.max_steer_rate * self.world.dt)) ** 2
        self.snap = kept[gap.argmin(1)]                                          # [S]: itself where in the table
        r = self.robot
        self.backups = None if walls is None else backup_support(
            g, max_speed=r.max_speed, max_accel=r.max_accel, max_steer_rate=r.max_steer_rate, dt=self.world.dt,
            circle_speed=walls.circle_speed, circles=walls.circles, horizon=walls.horizon, directions=walls.directions)
        self.holds = ((g.successor == torch.arange(g.successor.shape[0])[:, None]) & g.feasible).any(1)   # [S]
        self.in_keys, self.out_keys = [in_key], [out_key]

    @classmethod
    def from_file(cls, path, feasibility, robot: LeaderConfig, world: WorldConfig,
                  walls: WallShieldConfig | None = None, beam: BeamPlanConfig | None = None) -> "MinTimeLeader":
        """The leader of the table saved at ``path`` (:func:`hhypidrl.min_time.save_table`), which must have been
        solved for the limit of ``feasibility`` (a :class:`~hhypidrl.config.FeasibilityConfig` with an acceleration
        limit that the leader observes), ``robot`` and ``world``; ``ValueError`` otherwise. ``walls``: the shield,
        ``beam``: the plan, if any."""
        if not (feasibility.accel_enabled and feasibility.observe):
            raise ValueError("a min-time leader drives under a follower acceleration limit it observes "
                             "(FeasibilityConfig.follower_max_accel > 0, observe)")
        return cls(load_table_for(path, feasibility, robot, world), robot=robot, world=world, walls=walls, beam=beam)

    def _moves(self, s: torch.Tensor, dist: torch.Tensor, bearing: torch.Tensor):
        """From grid states ``s [...]`` with the target at ``dist, bearing [...]``: each move's feasibility, grid
        state, speed and steering after it, and the target carried through it (all ``[..., K]``)."""
        g = self.table.grid
        nxt = g.successor[s]
        v1, p1 = g.speeds[nxt // self.n_phi].float(), g.angles[nxt % self.n_phi].float()
        turn = v1 * torch.tan(p1) / self.robot.wheelbase * self.world.dt
        d1, b1 = target_after_move(dist.unsqueeze(-1), bearing.unsqueeze(-1), v1, turn, self.world.dt)
        return g.feasible[s], nxt, v1, p1, d1, b1

    def _steps_left(self, nxt: torch.Tensor, dist: torch.Tensor, bearing: torch.Tensor) -> torch.Tensor:
        """The table's steps left at grid states ``nxt`` with the target at ``dist, bearing`` (all ``[..., K]``)."""
        return self.table.lookup(self.table.row_of[nxt].clamp_min(0), dist, bearing)

    def _shield(self, ok: torch.Tensor, steps: torch.Tensor, nxt: torch.Tensor, raw: torch.Tensor, v1: torch.Tensor,
                p1: torch.Tensor, d1: torch.Tensor, b1: torch.Tensor) -> torch.Tensor:
        """``steps [B, K]`` with ``inf`` for the moves after which no backup keeps ``margin`` inside the world, in the
        rows where one does; in the others only the move whose backup comes nearest to it is left. A move that reaches
        the target, after which a feasible move does, or which the limit lets it hold to the target inside the world
        (within ``hold_steps``), ends the episode first and counts as safe (the target lies inside the world)."""
        dist, reached = raw[..., 6], d1 < self.table.target_radius
        w, dt = self.world, self.world.dt
        x, y, theta = raw[..., 0:1], raw[..., 1:2], raw[..., 2:3]
        x1, y1 = x + v1 * torch.cos(theta) * dt, y + v1 * torch.sin(theta) * dt
        theta1 = theta + v1 * torch.tan(p1) / self.robot.wheelbase * dt
        clear = backup_clearance(self.backups, nxt, x1, y1, theta1, w.width, w.height).amax(-1)
        clear = torch.where(ok, clear, torch.full_like(clear, -math.inf))
        safe = (clear >= self.walls.margin) | (ok & reached)
        r = self.table.target_radius
        near = (dist < r + 2 * self.robot.max_speed * dt).nonzero().view(-1)
        if near.numel():
            ok2, _, _, _, d2, _ = self._moves(nxt[near], d1[near], b1[near])
            safe[near] |= ok[near] & (ok2 & (d2 < r)).any(-1)
        reach = r + self.robot.max_speed * dt * (self.walls.hold_steps + 1)
        hold = ok & ~safe & self.holds[nxt] & (dist < reach)[:, None]
        if self.walls.hold_steps and bool(hold.any()):
            i, k = hold.nonzero(as_tuple=True)
            target = leader_target(raw[i])
            safe[i, k] = hold_reaches_target(x1[i, k], y1[i, k], theta1[i, k], v1[i, k], (theta1 - theta)[i, k], target,
                                             r, w.width, w.height, self.walls.margin, dt, self.walls.hold_steps)
        nearest = torch.zeros_like(safe).scatter_(-1, clear.argmax(-1, keepdim=True), True)
        keep = torch.where(safe.any(-1, keepdim=True), safe, nearest & torch.isfinite(clear))
        return torch.where(keep | ~keep.any(-1, keepdim=True), steps, torch.full_like(steps, math.inf))

    def _decide(self, obs: torch.Tensor):
        """The greedy (or shielded) choice from normalised observations ``obs [B, >= 9]`` (CPU): the raw values,
        the steering angle, the snapped grid state, whether any move is feasible and the chosen move ``[B]``."""
        t, robot = self.table, self.robot
        raw = obs[..., :8] * leader_obs_scale(self.world, robot).to(obs)
        phi = obs[..., 8].contiguous() * robot.max_steer
        iv, ip = torch.bucketize(raw[..., 3].contiguous(), self.speed_cuts), torch.bucketize(phi, self.angle_cuts)
        s = self.snap[iv * self.n_phi + ip]
        dist, bearing = raw[..., 6], raw[..., 7]                                 # psi = atan2(dy, dx) - theta
        ok, nxt, v1, p1, d1, b1 = self._moves(s, dist, bearing)                  # [B, K]
        steps = self._steps_left(nxt, d1, b1)
        if self.lookahead == 2:
            ok2, nxt2, _, _, d2, b2 = self._moves(nxt, d1, b1)                   # [B, K, K]
            after = torch.where(ok2, self._steps_left(nxt2, d2, b2), torch.full_like(d2, math.inf)).amin(-1)
            steps = torch.where(d1 < t.target_radius, torch.zeros_like(steps),
                                torch.where(torch.isfinite(after), 1 + after, steps))
        steps = torch.where(ok, steps, torch.full_like(steps, math.inf))
        if self.backups is not None:
            steps = self._shield(ok, steps, nxt, raw, v1, p1, d1, b1)
        return raw, phi, s, ok.any(-1), steps.argmin(-1)

    def _action(self, raw: torch.Tensor, phi: torch.Tensor, s: torch.Tensor, move: torch.Tensor,
                any_ok: torch.Tensor) -> torch.Tensor:
        """The normalised action ``[B, 2]`` that makes ``move`` from grid states ``s``; where no move is feasible
        (``~any_ok``) it holds speed and steering."""
        g, robot = self.table.grid, self.robot
        nxt = g.successor[s, move]
        v1, p1 = g.speeds[nxt // self.n_phi].float(), g.angles[nxt % self.n_phi].float()
        accel = ((v1 - raw[..., 3]) / (robot.max_accel * self.world.dt)).clamp(-1.0, 1.0)
        steer = (p1 / robot.max_steer).clamp(-1.0, 1.0)
        hold = torch.stack((torch.zeros_like(accel), (phi / robot.max_steer).clamp(-1.0, 1.0)), -1)
        return torch.where(any_ok[:, None], torch.stack((accel, steer), -1), hold)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.in_keys[0])
        if obs.shape[-1] < 9:
            raise ValueError(f"MinTimeLeader reads the steering angle at observation index 8 (a leader env with "
                             f"feasibility.observe); got {obs.shape[-1]} values")
        dev = obs.device
        raw, phi, s, any_ok, move = self._decide(obs.cpu())
        if self.beam is not None:
            move, any_ok = self._planned(raw, s, move, any_ok)
        tensordict.set(self.out_keys[0], self._action(raw, phi, s, move, any_ok).to(dev))
        return tensordict

    def _obs(self, s: torch.Tensor, x: torch.Tensor, y: torch.Tensor, theta: torch.Tensor,
             target: torch.Tensor) -> torch.Tensor:
        """The normalised observation ``[B, 9]`` (float32) of a leader in grid states ``s`` at poses ``(x, y,
        theta)`` with ``target [B, 2]``, as the env writes it."""
        g = self.table.grid
        v, phi = g.speeds[s // self.n_phi].float(), g.angles[s % self.n_phi].float()
        raw = leader_raw_observation(x.float(), y.float(), wrap_angle(theta).float(), v, target.float())
        return torch.cat((raw / leader_obs_scale(self.world, self.robot), (phi / self.robot.max_steer)[:, None]), -1)

    def policy_steps(self, s: torch.Tensor, x: torch.Tensor, y: torch.Tensor, theta: torch.Tensor,
                     target: torch.Tensor, max_steps: int) -> torch.Tensor:
        """This leader's own steps (``-1``: it leaves the world, finds no move or needs more than ``max_steps``)
        from grid states ``s [B]`` at poses ``(x, y, theta)`` to ``target [B, 2]``, rolled on its grid (float64)."""
        g, dt, r = self.table.grid, self.world.dt, self.table.target_radius
        s, x, y, theta, target = s.clone(), x.double().clone(), y.double().clone(), theta.double().clone(), target.double()
        steps = torch.full((s.numel(),), -1, dtype=torch.long)
        live = torch.ones(s.numel(), dtype=torch.bool)
        for t in range(1, max_steps + 1):
            i = live.nonzero().view(-1)
            if i.numel() == 0:
                break
            _, _, _, any_ok, move = self._decide(self._obs(s[i], x[i], y[i], theta[i], target[i]))
            s[i], x[i], y[i], theta[i] = grid_step(g, s[i], move, x[i], y[i], theta[i], dt)
            reached = torch.hypot(x[i] - target[i, 0], y[i] - target[i, 1]) < r
            steps[i[reached & any_ok]] = t
            live[i[reached | ~any_ok | outside_world(x[i], y[i], self.world.width, self.world.height)]] = False
        return steps

    def _plan_rows(self, rows: torch.Tensor, raw: torch.Tensor, s: torch.Tensor, target: torch.Tensor) -> None:
        """Plan for ``rows`` (one per target) from their current state toward ``target [len(rows), 2]`` and keep each
        plan, with length 0 where it does not beat :meth:`policy_steps` (the target then counts as tried)."""
        b, w, g = self.beam, self.world, self.table.grid
        x, y, theta = raw[rows, 0].double(), raw[rows, 1].double(), raw[rows, 2].double()
        margin = 0.0 if self.walls is None else self.walls.margin
        plan = beam_plan(self.table, s[rows], x, y, theta, target, width=b.width, max_steps=b.max_steps,
                         world_width=w.width, world_height=w.height, margin=margin,
                         backups=self.backups, position_cell=b.position_cell, heading_cell=b.heading_cell,
                         top_speed=self.robot.max_speed, max_nodes=b.max_nodes)
        own = self.policy_steps(s[rows], x, y, theta, target, b.max_steps)
        use = (plan.steps > 0) & ((own < 0) | (plan.steps < own))
        n, T = rows.numel(), b.max_steps
        pose, state = torch.zeros(n, T, 3, dtype=torch.float64), torch.zeros(n, T, dtype=torch.long)
        px, py, pth, ps = x.clone(), y.clone(), theta.clone(), s[rows].clone()
        for t in range(T):
            pose[:, t], state[:, t] = torch.stack((px, py, pth), -1), ps
            k = plan.moves[:, t]
            on = k >= 0
            if not bool(on.any()):
                break
            ps, px, py, pth = (torch.where(on, a, b) for a, b in
                               zip(grid_step(g, ps, k.clamp_min(0), px, py, pth, w.dt), (ps, px, py, pth)))
        new = {"target": target, "length": torch.where(use, plan.steps, torch.zeros_like(plan.steps)),
               "moves": plan.moves, "pose": pose, "state": state}
        old = self._plans
        self._plans = new if old is None else {k: torch.cat((old[k], v))[-MAX_PLANS:] for k, v in new.items()}
        self.plans_used += int(use.sum())
        self.plans_made += n

    def _plan_of(self, target: torch.Tensor) -> torch.Tensor:
        """Each row's kept plan for ``target [B, 2]`` (index into the plans; ``-1``: none)."""
        if self._plans is None:
            return torch.full((target.shape[0],), -1, dtype=torch.long)
        near = ((target[:, None] - self._plans["target"][None]).abs() <= PLAN_TOLERANCE).all(-1)     # [B, P]
        return torch.where(near.any(-1), near.int().argmax(-1), torch.full_like(near[:, 0], -1, dtype=torch.long))

    def _planned(self, raw: torch.Tensor, s: torch.Tensor, move: torch.Tensor, any_ok: torch.Tensor):
        """``move, any_ok`` with the plan's move in the rows whose state lies on the plan kept for their target. A
        function of the observation (any batch, any order: the follower env's preview asks for the leader's next
        steps from predicted states); targets with no plan kept are planned first, all of them with ``beam.replan``,
        else only in the first call."""
        target = leader_target(raw).double()
        j = self._plan_of(target)
        new = (j < 0) if (self.beam.replan or not self._planned_once) else torch.zeros_like(j, dtype=torch.bool)
        self._planned_once = True
        if bool(new.any()):
            rows = new.nonzero().view(-1)
            _, group = torch.unique(torch.round(target[rows] / PLAN_TOLERANCE).long(), dim=0, return_inverse=True)
            _, lead = first_per(group, torch.ones_like(group, dtype=torch.bool), int(group.max()) + 1)
            self._plan_rows(rows[lead], raw, s, target[rows[lead]])      # one row per distinct target
            j = self._plan_of(target)
        has = j >= 0
        if not bool(has.any()):
            return move, any_ok
        p, i = self._plans, has.nonzero().view(-1)
        jj = j[i]
        steps = torch.arange(p["moves"].shape[1])
        pose = p["pose"][jj]                                                             # [n, T, 3]
        match = (steps[None] < p["length"][jj, None]) & (p["state"][jj] == s[i, None]) & \
            ((raw[i, None, :2].double() - pose[..., :2]).abs() <= PLAN_TOLERANCE).all(-1) & \
            (wrap_angle(raw[i, None, 2].double() - pose[..., 2]).abs() <= PLAN_TOLERANCE)
        on = match.any(-1)
        t = match.int().argmax(-1)
        move, any_ok = move.clone(), any_ok.clone()
        move[i[on]] = p["moves"][jj[on], t[on]]
        any_ok[i[on]] = True
        return move, any_ok

    def reset_plans(self) -> None:
        """Forget every plan: the next call plans afresh (needed for new episodes with ``beam.replan = False``)."""
        self._plans, self._planned_once = None, False
