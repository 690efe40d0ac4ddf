"""The one-world baseline: :class:`hhypidrl.envs.FormationEnv`'s dynamics as a plain numpy ``gymnasium.Env``.

What a user without batching would write: one world, stepped in Python with numpy, the leader
driven by the same pursuit rule as :class:`hhypidrl.agents.scripted.PursuitLeader`, the followers by
the HM-DRL law (``v = v_ff + v_pd + v_rl``, filtered derivative, speed saturation), the SPEC §6
observation ``[N, 12 + 4(N-1)]``, the SPEC §7 reward and the same termination rules. It reads every
constant from a :class:`~hhypidrl.config.FormationEnvConfig`; ``tests/test_benchmarks_smoke.py``
checks one step against ``FormationEnv`` from the same state.
"""
from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from hhypidrl.config import FormationEnvConfig
from hhypidrl.formations import formation_offsets


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def _rot(vec, th):
    c, s = math.cos(th), math.sin(th)
    return np.stack((c * vec[..., 0] - s * vec[..., 1], s * vec[..., 0] + c * vec[..., 1]), -1)


class NumpyFormationEnv(gym.Env):
    """One leader-follower world; action ``[N, 2]`` residual in ``[-1, 1]``, observation ``[N, obs_dim]``."""

    def __init__(self, config: FormationEnvConfig | None = None, cruise_speed: float = 2.4, steer_gain: float = 2.0):
        self.cfg = config or FormationEnvConfig()
        if self.cfg.follower.saturation != "speed":
            raise ValueError("the numpy baseline implements speed saturation only")
        self.r = formation_offsets(self.cfg.formation, self.cfg.follower).numpy().astype(np.float64)
        self.n = len(self.r)
        self.d_star = np.linalg.norm(self.r[:, None] - self.r[None], axis=-1)
        self.cruise_speed, self.steer_gain = cruise_speed, steer_gain
        obs_dim = 12 + 4 * (self.n - 1)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (self.n, obs_dim), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.n, 2), np.float32)
        c = self.cfg
        r, v, a = c.formation.r_norm, c.follower.max_speed, c.leader.max_accel
        self.scale = np.array([r, r, v, v, v, c.omega_norm, a, a] + [r, r, v, v] * (self.n - 1) + [r, r, r, r])

    # ------------------------------------------------------------------ state
    def set_state(self, pose, target, p_follower) -> np.ndarray:
        """Start an episode from a given leader pose ``(x, y, theta)``, target and follower positions."""
        self.pose, self.target = np.array(pose, float), np.array(target, float)
        self.p = np.array(p_follower, float)
        self.vel = np.zeros((self.n, 2))
        self.v = self.phi = self.omega = self.alpha = self.accel = 0.0
        self.t = 0
        self.rate = np.zeros((self.n, 2))
        self._features()
        self.hist = np.repeat(self.e_norm[:, None], 2, 1)
        return self._obs()

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        c, rng = self.cfg, self.np_random
        m = c.leader.spawn_margin
        while True:
            s = m + rng.random(2) * (np.array([c.world.width, c.world.height]) - 2 * m)
            t = m + rng.random(2) * (np.array([c.world.width, c.world.height]) - 2 * m)
            if np.linalg.norm(s - t) >= c.leader.min_start_target_dist:
                break
        th = (rng.random() * 2 - 1) * math.pi
        slots = s + _rot(self.r, th)
        for _ in range(c.spawn_tries):
            u = rng.random((self.n, 2))
            rad, ang = c.follower.spawn_radius * np.sqrt(u[:, 0]), 2 * math.pi * u[:, 1]
            p = slots + np.stack((rad * np.cos(ang), rad * np.sin(ang)), -1)
            if not self._collided(p, s):
                break
        return self.set_state((s[0], s[1], th), t, p), {}

    # ------------------------------------------------------------------ maths
    def _collided(self, p, lead) -> bool:
        f = self.cfg.follower
        d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(self.n) * 1e9
        return bool((d < f.collide_follower).any() or (np.linalg.norm(p - lead, axis=-1) < f.collide_leader).any())

    def _features(self):
        th = self.pose[2]
        p_d = self.pose[:2] + _rot(self.r, th)
        self.e = _rot(p_d - self.p, -th)
        self.e_norm = np.linalg.norm(self.p - p_d, axis=-1)
        self.d_ff = np.linalg.norm(self.p[:, None] - self.p[None], axis=-1)
        self.e_dist = np.abs(self.d_ff - self.d_star).sum(-1) / max(self.n - 1, 1)

    def _obs(self) -> np.ndarray:
        th, n = self.pose[2], self.n
        rel = _rot(self.vel, -th) - np.array([self.v, 0.0])
        lead = np.array([self.v, self.omega, self.accel, self.v * self.omega])
        rows = []
        for i in range(n):
            peers = [np.concatenate((self.p[j] - self.p[i], self.vel[j] - self.vel[i])) for j in range(n) if j != i]
            rows.append(np.concatenate([self.e[i], rel[i], lead, *peers, self.hist[i],
                                        [self.e_norm.mean(), self.e_dist.mean()]]))
        return (np.stack(rows) / self.scale).astype(np.float32)

    def step(self, action):
        c, dt = self.cfg, self.cfg.world.dt
        lc, ctl = c.leader, c.control
        x, y, th = self.pose
        # followers: HM-DRL command from the state at t
        perp = np.stack((-self.r[:, 1], self.r[:, 0]), -1)
        v_ff = (np.array([self.v, 0.0]) + self.omega * perp
                - ctl.ff_centripetal_scale * dt * self.omega ** 2 * self.r + dt * self.alpha * perp)
        v_local = v_ff + ctl.kp * self.e + ctl.kd * self.rate + ctl.a_scaling * np.clip(action, -1.0, 1.0)
        vel = _rot(v_local, th)
        speed = np.linalg.norm(vel, axis=-1, keepdims=True)
        vel = vel * np.minimum(c.follower.max_speed / np.maximum(speed, 1e-12), 1.0)
        # leader: pursuit action from the state at t, then Ackermann step
        dx, dy = self.target[0] - x, self.target[1] - y
        psi = _wrap(math.atan2(dy, dx) - th)
        acc = min(max((self.cruise_speed - self.v) / (lc.max_accel * dt), -1.0), 1.0)
        steer = min(max(self.steer_gain * psi / lc.max_steer, -1.0), 1.0)
        v1 = min(max(self.v + acc * lc.max_accel * dt, 0.0), lc.max_speed)
        dphi = lc.max_steer_rate * dt
        phi1 = min(max(self.phi + min(max(steer * lc.max_steer - self.phi, -dphi), dphi), -lc.max_steer), lc.max_steer)
        th1 = _wrap(th + v1 * math.tan(phi1) / lc.wheelbase * dt)
        self.pose = np.array([x + v1 * math.cos(th) * dt, y + v1 * math.sin(th) * dt, th1])
        omega1 = _wrap(th1 - th) / dt
        self.alpha, self.omega, self.accel = (omega1 - self.omega) / dt, omega1, (v1 - self.v) / dt
        self.v, self.phi = v1, phi1
        self.p, self.vel = self.p + vel * dt, vel
        e_prev, pos_prev = self.e, self.e_norm
        self.hist = np.stack((self.hist[:, 1], pos_prev), -1)
        self._features()
        b = ctl.filter_tau / (ctl.filter_tau + dt)
        self.rate = b * self.rate + (1 - b) * (self.e - e_prev) / dt
        # events and reward at t+1
        x1, y1 = self.pose[:2]
        reached = math.hypot(self.target[0] - x1, self.target[1] - y1) < lc.target_radius
        outside = x1 < 0 or x1 > c.world.width or y1 < 0 or y1 > c.world.height
        collided = self._collided(self.p, self.pose[:2])
        rw = c.reward
        e = self.e_norm
        near_l = np.clip(1 - np.linalg.norm(self.p - self.pose[:2], axis=-1) / rw.safe_dist_leader, 0, None)
        near_f = np.clip(1 - self.d_ff / rw.safe_dist_follower, 0, None) * (1 - np.eye(self.n))
        reward = (rw.pos_scale * np.exp(-rw.pos_decay * e) + rw.spacing_scale * np.exp(-rw.spacing_decay * self.e_dist)
                  + np.where(e < rw.holding_radius, rw.holding_scale * np.exp(-rw.holding_decay * e ** 2), 0.0)
                  + rw.progress_scale * np.maximum(pos_prev - e, 0.0)
                  - rw.proximity_scale * (near_l ** 2 + (near_f ** 2).sum(-1)))
        if collided:
            reward = reward + rw.collision_penalty
        elif reached:
            reward = reward + np.where(e < rw.arrival_radius, rw.arrival_bonus, 0.0)
        self.t += 1
        terminated = reached or outside or collided
        truncated = (self.t >= c.world.max_steps) and not terminated
        return self._obs(), reward.astype(np.float32), terminated, truncated, {}
