"""One leader for any formation (issue 21): the feasibility functions with a formation per world, offsets
``[B, N, 2]``, give what each world's own ``[N, 2]`` offsets give, and keep every world's own slots within the limits,
also through the transforms' ``offsets=``."""
import pytest
import torch

from hhypidrl.accel_feasibility import (accel_limit_features, command_targets, limit_leader_accel,
                                        max_slot_velocity_change)
from hhypidrl.config import FeasibilityConfig, LeaderConfig, RandomFormationConfig, WorldConfig
from hhypidrl.feasibility import (curvature_candidates, least_speed_factor, limit_features, limit_leader_action,
                                  slot_speeds, yaw_rate_interval)
from hhypidrl.formation_sampler import random_formation
from hhypidrl.formations import formation_offsets
from hhypidrl.transforms import FeasibilityObservation, LeaderFeasibility

ROBOT, DT, B = LeaderConfig(), WorldConfig().dt, 12
FEAS = FeasibilityConfig(enabled=True, follower_max_accel=3.0, observe=True)    # speed and acceleration limits
S, MAX_CHANGE = FEAS.max_slot_speed, FEAS.max_slot_accel * DT
# Batched and per-world calls run the same float32 ops on the same numbers, only broadcast, so they agree to
# rounding (vectorised and scalar kernels may differ in the last bit): ~1e-6 relative, nowhere near a real change.
CLOSE = dict(atol=1e-6, rtol=1e-5)
SIZES = pytest.mark.parametrize("n", [2, 4, 6])


def _formations(n: int) -> torch.Tensor:
    """``[B, n, 2]``: the first ``B`` train formations with ``n`` slots (each its own geometry)."""
    cfg = RandomFormationConfig(n_min=n, n_max=n)
    return torch.stack([formation_offsets(random_formation(k, "train", cfg)) for k in range(B)])


def _state(seed: int) -> tuple[torch.Tensor, ...]:
    """Random leader action ``[B, 2]`` (half of it at full scale), speed and steering angle ``[B]``: the speed
    limit binds in about half the worlds, the acceleration limit in most."""
    g = torch.Generator().manual_seed(seed)
    action = 2 * torch.rand(B, 2, generator=g) - 1
    action[::2] = action[::2].sign()                                           # full commands: the limits bind
    v = ROBOT.max_speed * torch.rand(B, generator=g).sqrt()                     # biased to fast
    return action, v, ROBOT.max_steer * (2 * torch.rand(B, generator=g) - 1)


def _same_per_world(fn, offsets, *rows, **kw):
    """``fn(*rows, offsets, **kw)`` for all worlds at once equals ``fn`` world by world with its own offsets."""
    def call(r, *x):
        out = fn(*x, r, **kw)
        return torch.stack(out, -1) if isinstance(out, tuple) else out
    batched = call(offsets, *rows)
    single = torch.cat([call(r, *(x[i:i + 1] for x in rows)) for i, r in enumerate(offsets)])
    torch.testing.assert_close(batched, single, **CLOSE)
    return batched


@SIZES
def test_speed_limit_functions_match_per_world(n):
    offsets, (action, v, phi) = _formations(n), _state(n)
    assert curvature_candidates(offsets).shape == (B, 1 + n + n * (n - 1) // 2)
    torch.testing.assert_close(curvature_candidates(offsets), torch.stack([curvature_candidates(r) for r in offsets]))
    _same_per_world(yaw_rate_interval, offsets, v, max_slot_speed=S)
    k = torch.tan(phi) / ROBOT.wheelbase
    _same_per_world(least_speed_factor, offsets, k - 0.3, k + 0.3)
    assert _same_per_world(limit_features, offsets, v, phi, max_slot_speed=S, robot=ROBOT).shape == (B, 3)
    for gives_way in ("speed", "steering"):
        out = _same_per_world(limit_leader_action, offsets, action, v, phi, max_slot_speed=S, robot=ROBOT, dt=DT,
                              gives_way=gives_way)
        assert not torch.equal(out, action)                           # the limit binds in some worlds


@SIZES
def test_accel_limit_functions_match_per_world(n):
    offsets, (action, v, phi) = _formations(n), _state(10 + n)
    action = limit_leader_action(action, v, phi, offsets, max_slot_speed=S, robot=ROBOT, dt=DT)
    kw = dict(max_change=MAX_CHANGE, robot=ROBOT, dt=DT, hold_share=FEAS.accel_hold_share, max_slot_speed=S)
    _same_per_world(limit_leader_accel, offsets, action, v, phi, **kw)
    assert _same_per_world(accel_limit_features, offsets, v, phi, **kw).shape == (B, 4)


@SIZES
def test_transforms_take_per_world_offsets(n):
    offsets, (action, v, phi) = _formations(n), _state(20 + n)
    limit, obs = LeaderFeasibility(FEAS), FeasibilityObservation(FEAS)
    for i, r in enumerate(offsets):
        own = slice(i, i + 1)
        torch.testing.assert_close(limit.limit(action, v, phi, offsets=offsets)[own],
                                   LeaderFeasibility(FEAS, offsets=r).limit(action[own], v[own], phi[own]), **CLOSE)
        torch.testing.assert_close(obs.features(v, phi, offsets=offsets)[own],
                                   FeasibilityObservation(FEAS, offsets=r).features(v[own], phi[own]), **CLOSE)


@SIZES
@pytest.mark.parametrize("via", ["functions", "transform"])
def test_property_every_world_keeps_its_own_slots_within_the_limits(n, via):
    """Full-scale random commands from rest, 60 steps in ``B`` worlds, each with its own formation: no slot of a
    world's own formation is faster than ``kappa v_f,max`` or changes its velocity by more than ``kappa_a a_f dt``
    (the same commands unlimited exceed the speed)."""
    offsets, g, transform = _formations(n), torch.Generator().manual_seed(30 + n), LeaderFeasibility(FEAS)
    v = phi = v_free = phi_free = torch.zeros(B)
    fastest, change, free = [], [], []
    for _ in range(60):
        action = (2 * torch.rand(B, 2, generator=g) - 1).sign()
        v_free, phi_free = command_targets(action, v_free, phi_free, ROBOT, DT)      # the same commands, unlimited
        free.append(slot_speeds(v_free, v_free * torch.tan(phi_free) / ROBOT.wheelbase, offsets).amax(-1))
        if via == "transform":
            action = transform.limit(action, v, phi, offsets=offsets)
        else:
            action = limit_leader_action(action, v, phi, offsets, max_slot_speed=S, robot=ROBOT, dt=DT)
            action = limit_leader_accel(action, v, phi, offsets, max_change=MAX_CHANGE, robot=ROBOT, dt=DT,
                                        hold_share=FEAS.accel_hold_share, max_slot_speed=S)
        v1, phi1 = command_targets(action, v, phi, ROBOT, DT)
        fastest.append(slot_speeds(v1, v1 * torch.tan(phi1) / ROBOT.wheelbase, offsets).amax(-1))
        change.append(max_slot_velocity_change(v, phi, v1, phi1, offsets, wheelbase=ROBOT.wheelbase, dt=DT))
        v, phi = v1, phi1
    fastest, change = torch.stack(fastest), torch.stack(change)               # [T, B]
    assert int((fastest > S * (1 + 1e-5)).sum()) == 0                         # 0 slots above the limit, every world
    assert float(change.max()) <= MAX_CHANGE * (1 + 1e-5)
    assert float(fastest[-10:].mean()) > 0.5                                  # and the leaders still drive
    assert (torch.stack(free) > S).any()                                      # the commands ask for infeasible motion
