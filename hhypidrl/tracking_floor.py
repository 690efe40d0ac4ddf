"""The certified floor on test episodes: the lowest AvgPosErr any follower controller limited to ``v_f,max`` could
reach behind a leader (issue 4; ``recipes/tracking_bound.py``, ``recipes/kappa_pareto.py``), also under a follower
acceleration limit (``FollowerConfig.max_accel``, SPEC §13, issue 19).

:func:`floor_episodes` rolls FF + PD out with collisions off, so that every episode has the length its leader gives
it (a controller that meets the success criterion does not collide), and keeps each follower's start and desired
path, which depend only on the leader. :func:`error_sum_bounds` solves :func:`hhypidrl.oracle.tracking_bounds` on
them, and under an acceleration limit also :func:`hhypidrl.accel_floor.accel_tracking_bounds`;
:func:`per_episode_mean` turns the error sums into each episode's AvgPosErr.
"""
from __future__ import annotations

import time

import torch

from .accel_floor import accel_tracking_bounds, receding_horizon_errors
from .config import FeasibilityConfig, FormationConfig, FormationEnvConfig
from .envs import make_formation_env
from .follower_eval import ZeroResidual
from .kinematics import yaw_rate
from .oracle import tracking_bounds
from .rollouts import rollout_first_episodes


def floor_config(formation: str, feasibility: FeasibilityConfig | None = None, max_accel: float = 0.0,
                 **control) -> FormationEnvConfig:
    """The test episodes' env (deterministic leader, nominal) for a named ``formation``; ``feasibility``: the limit
    the leader runs under; ``max_accel``: the followers' acceleration limit ``FollowerConfig.max_accel`` (0: off);
    ``control``: :class:`~hhypidrl.config.ControlConfig` fields (``ff_source``, ...)."""
    cfg = FormationEnvConfig(formation=FormationConfig(name=formation), leader_deterministic=True,
                             feasibility=feasibility or FeasibilityConfig())
    return cfg.replace(follower=cfg.follower.replace(max_accel=max_accel), control=cfg.control.replace(**control))


def floor_episodes(config: FormationEnvConfig, n: int, seed: int, leader) -> dict:
    """FF + PD of ``config`` (its feed-forward; residual and collisions switched off) on ``n`` episodes from ``seed``
    (the worlds ``config``'s env draws, its spawn included), under ``config.follower.max_accel`` if set.

    Returns the follower starts ``p0 [E, N, 2]`` and start velocities ``v0 [E, N, 2]`` (zero: at rest), desired
    paths ``desired [E, T, N, 2]`` (after each step), the step mask ``valid [E, T]``, the per-step formation-mean
    position error ``pos_err [E, T]``, the leader's ``reached [E]`` and ``steps [E]``, the per-step limit ``step``
    [m], the follower's ``max_speed`` [m/s], ``max_accel`` [m/s^2] (0: off) and the step ``dt`` [s], and what
    :func:`hhypidrl.oracle.plan_residual` needs: ``leader_path``, ``start`` and ``offsets`` (float64).
    """
    spawn_cfg = config.replace(control=config.control.replace(use_rl=False))
    cfg = spawn_cfg.replace(follower=config.follower.replace(collide_follower=0.0, collide_leader=0.0))
    spawn_env = make_formation_env(spawn_cfg, num_envs=n, leader_policy=leader)
    env = make_formation_env(cfg, num_envs=n, leader_policy=leader)
    spawn_env.set_seed(seed)
    with torch.no_grad():
        # the spawn redraws followers that start in collision, so the worlds come from the env with collisions on:
        # the episodes every controller is tested on
        first = spawn_env.reset()
        ro = rollout_first_episodes(env, ZeroResidual(env.full_action_spec["followers", "action"].shape),
                                    cfg.world.max_steps, tensordict=first)
    nxt = ro.get("next")
    done = nxt.get("done")[..., 0]
    valid = ~((done.long().cumsum(-1) - done.long()) > 0)
    leader_path = {"theta": ro.get("leader_pose")[..., 2], "v": ro.get("leader_speed")[..., 0],
                   "omega": ro.get("leader_omega")[..., 0], "alpha": ro.get("leader_alpha")[..., 0],
                   "desired": nxt.get(("followers", "desired_position")), "theta_next": nxt.get("leader_pose")[..., 2],
                   "v_next": nxt.get("leader_speed")[..., 0],
                   "omega_next": yaw_rate(nxt.get("leader_speed")[..., 0], nxt.get("leader_steer")[..., 0],
                                          cfg.leader.wheelbase)}
    return {"p0": first.get(("followers", "position")), "v0": first.get(("followers", "velocity")),
            "desired": nxt.get(("followers", "desired_position")),
            "valid": valid, "pos_err": nxt.get(("followers", "position_error"))[..., 0].mean(-1),
            "reached": (nxt.get("reached")[..., 0] & valid).any(-1), "steps": valid.sum(-1),
            "step": cfg.follower.max_speed * cfg.world.dt, "max_speed": cfg.follower.max_speed,
            "max_accel": cfg.follower.max_accel, "dt": cfg.world.dt,
            "leader_path": {k: v.double() for k, v in leader_path.items()},
            "start": {k: first.get(("followers", k)).double() for k in ("position", "error", "error_rate")},
            "offsets": env.base_env.offsets.double()}


def _per_follower(ep: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """``ep``'s desired paths ``[E, T, N, 2]`` as one problem per episode and follower, ``[E N, T, 2]``, with their
    step masks ``[E N, T]``."""
    e, t, n, _ = ep["desired"].shape
    return (ep["desired"].transpose(1, 2).reshape(e * n, t, 2),
            ep["valid"].unsqueeze(1).expand(e, n, t).reshape(e * n, t))


def error_sum_bounds(ep: dict, iters: int = 4000, timings: dict | None = None) -> dict[str, torch.Tensor]:
    """:func:`hhypidrl.oracle.tracking_bounds` for every episode and follower of :func:`floor_episodes`' ``ep``:
    ``lower``, ``upper``, ``greedy`` bounds on the least error sum of a speed-limited follower, each ``[E, N]``
    (float64). With ``ep["max_accel"] > 0`` also ``accel_lower``, ``accel_upper``: the bounds of
    :func:`hhypidrl.accel_floor.accel_tracking_bounds` under the acceleration limit as well, from the followers'
    start velocities. ``timings``, if given, gets the wall seconds of each: ``speed_s``, ``accel_s``."""
    e, _, n, _ = ep["desired"].shape
    flat, valid = _per_follower(ep)
    t0 = time.perf_counter()
    b = tracking_bounds(ep["p0"].reshape(e * n, 2), flat, valid, ep["step"], iters=iters)
    t1 = time.perf_counter()
    if ep.get("max_accel", 0.0) > 0:
        a = accel_tracking_bounds(ep["p0"].reshape(e * n, 2), ep["v0"].reshape(e * n, 2), flat, valid,
                                  ep["max_speed"], ep["max_accel"], ep["dt"])
        b.update(accel_lower=a["lower"], accel_upper=a["upper"])
    if timings is not None:
        timings.update(speed_s=t1 - t0, accel_s=time.perf_counter() - t1)
    return {k: v.reshape(e, n) for k, v in b.items()}


def per_episode_mean(error_sums: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Each episode's AvgPosErr ``[E]`` from the followers' error sums ``[E, N]`` and the step mask ``valid [E, T]``:
    ``sum_i S_i / (N T_k)``."""
    return error_sums.sum(-1) / (error_sums.shape[-1] * valid.sum(-1).to(error_sums.dtype))


def receding_error_sums(ep: dict, horizon: int, extrapolate: int = 0) -> torch.Tensor:
    """:func:`hhypidrl.accel_floor.receding_horizon_errors` for every episode and follower of :func:`floor_episodes`'
    ``ep`` (which needs ``ep["max_accel"] > 0``): the error sums ``[E, N]`` of the follower that previews the next
    ``horizon`` desired positions (and ``extrapolate`` more at the last one's velocity), from the same starts, on the
    same paths as the floor."""
    if not ep.get("max_accel", 0.0) > 0:
        raise ValueError("receding_error_sums: the episodes have no follower acceleration limit")
    e, _, n, _ = ep["desired"].shape
    flat, valid = _per_follower(ep)
    out = receding_horizon_errors(ep["p0"].reshape(e * n, 2), ep["v0"].reshape(e * n, 2), flat, valid,
                                  ep["max_speed"], ep["max_accel"], ep["dt"], horizon, extrapolate)
    return out["errors"].reshape(e, n)
