"""The certified tracking floor under a follower acceleration limit (hhypidrl.accel_floor, SPEC §13) against problems
solved by hand, the speed-only floor, and feasible paths.

Tolerances: Clarabel stops at a relative duality gap of 1e-8 (its default), and the reported bounds are checked
outside the solver (an exactly feasible path above, weak duality below), so ``upper - lower`` is what the tests
allow: about 1e-7 of the error sum here, asserted with margin as 1e-6 relative plus 1e-6 m."""

import pytest
from _recipes import load_recipe
import torch

from hhypidrl.accel_floor import accel_dual_bound, accel_tracking_bounds, feasible_velocities, receding_horizon_errors
from hhypidrl.oracle import tracking_bounds

V, DT = 5.4, 0.1


def _tol(x):
    return 1e-6 + 1e-6 * abs(float(x))


def _bounds(p0, d, a_f, v0=None, valid=None, **kw):
    p0, d = torch.as_tensor(p0, dtype=torch.float64).reshape(-1, 2), torch.as_tensor(d, dtype=torch.float64)
    d = d.reshape(p0.shape[0], -1, 2)
    v0 = torch.zeros_like(p0) if v0 is None else torch.as_tensor(v0, dtype=torch.float64).reshape(-1, 2)
    valid = torch.ones(d.shape[:2], dtype=torch.bool) if valid is None else valid
    return accel_tracking_bounds(p0, v0, d, valid, V, a_f, DT, **kw)


def _circle(n=4, t=60, radius=6.0, rate=0.06, seed=0):
    g = torch.Generator().manual_seed(seed)
    th = rate * torch.arange(1, t + 1.0, dtype=torch.float64)
    d = torch.stack((radius * torch.cos(th), radius * torch.sin(th)), -1).expand(n, t, 2)
    return d[:, 0] + 0.7 * torch.randn(n, 2, generator=g, dtype=torch.float64), d.clone()


def test_the_maximal_acceleration_ramp_from_rest_is_tracked_exactly():
    a_f, t = 3.0, 30
    speed = torch.clamp(a_f * DT * torch.arange(1, t + 1.0, dtype=torch.float64), max=V)   # reaches v_max at k = 17
    d = torch.stack((DT * speed.cumsum(0), torch.zeros(t, dtype=torch.float64)), -1) + torch.tensor([1.0, -2.0])
    b = _bounds([1.0, -2.0], d, a_f)
    assert -_tol(0) <= float(b["lower"]) <= float(b["upper"]) <= 1e-5
    # half the acceleration cannot keep up: the floor is well above zero
    assert float(_bounds([1.0, -2.0], d, a_f / 2)["lower"]) > 1.0


def test_one_and_two_steps_by_hand():
    a = 3.0 * DT                                                   # the velocity change per step, 0.3 m/s
    # T = 1 from rest: move a dt toward a target 1 m away
    assert float(_bounds([0, 0], [[0.0, 1.0]], 3.0)["upper"]) == pytest.approx(1 - a * DT, abs=1e-6)
    # T = 1 at full speed toward a target at the start: brake to v_max - a, overshoot (v_max - a) dt
    b = _bounds([0, 0], [[0.0, 0.0]], 3.0, v0=[V, 0.0])
    assert float(b["lower"]) == pytest.approx((V - a) * DT, abs=1e-6)
    assert float(b["upper"]) == pytest.approx((V - a) * DT, abs=1e-6)
    # T = 2, target 2 m away: e_1 = 2 - a dt, e_2 = 2 - 3 a dt (velocities a, 2a), each as small as it can be
    b = _bounds([0, 0], [[2.0, 0.0], [2.0, 0.0]], 3.0)
    assert float(b["lower"]) == pytest.approx(4 - 4 * a * DT, abs=1e-6)
    assert float(b["upper"]) == pytest.approx(4 - 4 * a * DT, abs=1e-6)
    # the second step past the episode's end does not count
    b = _bounds([0, 0], [[2.0, 0.0], [2.0, 0.0]], 3.0, valid=torch.tensor([[True, False]]))
    assert float(b["lower"]) == pytest.approx(2 - a * DT, abs=1e-6)


def test_a_limit_that_never_binds_gives_the_speed_only_floor():
    p0, d = _circle()
    valid = torch.ones(d.shape[:2], dtype=torch.bool)
    valid[1, 35:] = False
    speed = tracking_bounds(p0, d, valid, V * DT, iters=6000)
    assert bool(((speed["upper"] - speed["lower"]) < 1e-6).all())
    b = accel_tracking_bounds(p0, torch.zeros_like(p0), d, valid, V, 2 * V / DT, DT)   # a_f dt = 2 v_max
    for k in ("lower", "upper"):
        assert torch.allclose(b[k], speed[k], rtol=1e-6, atol=1e-6)


def test_the_floor_is_non_negative_and_grows_as_the_limit_tightens():
    p0, d = _circle(rate=0.12)
    prev = None
    for a_f in (100.0, 10.0, 3.0, 1.0, 0.3):
        b = _bounds(p0, d, a_f)
        assert bool((b["lower"] >= -1e-6).all()) and bool((b["upper"] - b["lower"] <= _tol(b["upper"].max())).all())
        if prev is not None:
            assert bool((b["lower"] >= prev - _tol(prev.max())).all())
        prev = b["upper"]


def test_the_returned_path_is_feasible_and_any_multipliers_give_a_lower_bound():
    p0, d = _circle(n=3, t=40, rate=0.1)
    a_f, v0 = 2.0, torch.tensor([[1.0, 0.0], [0.0, -3.0], [0.0, 0.0]], dtype=torch.float64)
    valid = torch.ones(d.shape[:2], dtype=torch.bool)
    b = accel_tracking_bounds(p0, v0, d, valid, V, a_f, DT)
    v = b["velocity"]
    dv = v - torch.cat((v0.unsqueeze(1), v[:, :-1]), 1)
    assert float(v.norm(dim=-1).max()) <= V * (1 + 1e-12) and float(dv.norm(dim=-1).max()) <= a_f * DT * (1 + 1e-12)
    assert torch.allclose(b["upper"], (p0.unsqueeze(1) + DT * v.cumsum(1) - d).norm(dim=-1).sum(-1))
    tol = _tol(b["upper"].max())                     # the solver's objective: between the two up to its tolerance
    assert bool((b["lower"] <= b["optimum"] + tol).all()) and bool((b["optimum"] <= b["upper"] + tol).all())
    g = torch.Generator().manual_seed(1)
    for _ in range(5):                               # random feasible paths never beat the floor...
        u = feasible_velocities(3 * torch.randn(3, 40, 2, generator=g, dtype=torch.float64), v0, V, a_f * DT)
        achieved = (p0.unsqueeze(1) + DT * u.cumsum(1) - d).norm(dim=-1).sum(-1)
        assert bool((b["lower"] <= achieved + 1e-9).all())
        # ...nor random multipliers the paths (weak duality holds for any lambda, eta)
        lam, eta = (3 * torch.randn(3, 40, 2, generator=g, dtype=torch.float64) for _ in range(2))
        assert bool((accel_dual_bound(lam, eta, p0, v0, d, valid, V, a_f * DT, DT) <= achieved + 1e-9).all())


def test_padding_the_horizon_does_not_change_the_floor():
    p0, d = _circle(n=3, t=47)
    valid = torch.arange(47).expand(3, 47) < torch.tensor([[47], [30], [12]])
    a, b = (accel_tracking_bounds(p0, torch.zeros_like(p0), d, valid, V, 3.0, DT, bucket=k) for k in (1, 25))
    assert torch.allclose(a["upper"], b["upper"], rtol=1e-6, atol=1e-6)
    assert torch.allclose(a["lower"], b["lower"], rtol=1e-6, atol=1e-6)


def test_bad_input_is_named():
    p0, d, valid = torch.zeros(1, 2), torch.zeros(1, 3, 2), torch.ones(1, 3, dtype=torch.bool)
    with pytest.raises(ValueError, match="a_f"):
        accel_tracking_bounds(p0, p0, d, valid, V, 0.0, DT)
    with pytest.raises(ValueError, match="shapes"):
        accel_tracking_bounds(p0, torch.zeros(2, 2), d, valid, V, 3.0, DT)
    with pytest.raises(ValueError, match="start velocity"):
        accel_tracking_bounds(p0, torch.tensor([[V + 1, 0.0]]), d, valid, V, 3.0, DT)


def test_the_env_ff_pd_under_the_limit_never_beats_the_floor():
    from hhypidrl.agents.scripted import PursuitLeader
    from hhypidrl.tracking_floor import error_sum_bounds, floor_config, floor_episodes, per_episode_mean
    cfg = floor_config("triangle", max_accel=3.0, ff_source="intent")
    assert cfg.follower.max_accel == 3.0
    ep = floor_episodes(cfg, 3, 5, PursuitLeader())
    assert ep["max_accel"] == 3.0 and float(ep["v0"].abs().max()) == 0.0
    b = error_sum_bounds(ep, iters=300)
    assert set(b) == {"lower", "upper", "greedy", "accel_lower", "accel_upper"}
    ff_pd = (ep["pos_err"].double() * ep["valid"]).sum(-1) / ep["valid"].sum(-1)
    floor = per_episode_mean(b["accel_lower"], ep["valid"])
    assert bool((floor <= ff_pd + 1e-5).all()) and bool((floor > per_episode_mean(b["upper"], ep["valid"])).all())
    assert set(error_sum_bounds({**ep, "max_accel": 0.0}, iters=5)) == {"lower", "upper", "greedy"}


def test_recipe_writes_the_floor_under_the_limit_and_refuses_a_bad_limit(tmp_path, capsys):
    recipe = load_recipe("tracking_bound")
    (row,) = recipe.main(["--leader", "pursuit", "--formations", "line", "--episodes", "2", "--iters", "100",
                          "--authority", "1", "--plan-iters", "3", "--follower-accel", "2.5", "--out", str(tmp_path)])
    assert row["follower_accel"] == 2.5 and row["planned"] is None and "skipped" in row["planned_skipped"]
    assert row["lower"] <= row["accel_lower"] <= row["accel_upper"] + 1e-9 <= row["ff_pd"] + 2e-9
    md = (tmp_path / "bound.md").read_text()
    assert "a_f = 2.5 m/s²" in md and md.count("| line |") == 3 and "part 3 (planned residual) skipped" in md
    for bad in ("0", "-1", "nan", "x"):
        with pytest.raises(SystemExit) as err:
            recipe.main(["--follower-accel", bad])
        assert err.value.code == 2
    assert "argument --follower-accel: must be a" in capsys.readouterr().err


def test_a_horizon_covering_the_episode_reaches_the_floor():
    """The principle of optimality: re-solving from the optimal path's state keeps it, so the receding-horizon
    follower that sees the whole rest of the episode reaches the floor's error sum (to the solver's tolerance)."""
    p0, d = _circle(n=3, t=30)
    valid = torch.ones(d.shape[:2], dtype=torch.bool)
    valid[1, 20:] = False
    b = accel_tracking_bounds(p0, torch.zeros_like(p0), d, valid, V, 2.0, DT)
    rh = receding_horizon_errors(p0, torch.zeros_like(p0), d, valid, V, 2.0, DT, horizon=30)
    assert torch.allclose(rh["errors"], b["upper"], rtol=1e-5, atol=1e-6)


def test_a_short_horizon_is_a_feasible_controller_above_the_floor():
    p0, d = _circle(n=3, t=30, seed=1)
    valid = torch.ones(d.shape[:2], dtype=torch.bool)
    b = accel_tracking_bounds(p0, torch.zeros_like(p0), d, valid, V, 2.0, DT)
    for horizon in (1, 5):
        rh = receding_horizon_errors(p0, torch.zeros_like(p0), d, valid, V, 2.0, DT, horizon=horizon)
        assert bool((rh["errors"] >= b["lower"] - 1e-6).all())
        v = rh["velocity"]
        change = torch.cat((v[:, :1], v[:, 1:] - v[:, :-1]), 1).norm(dim=-1)       # from rest
        assert float(change.max()) <= 2.0 * DT + 1e-9 and float(v.norm(dim=-1).max()) <= V + 1e-9
        path = p0.unsqueeze(1) + DT * v.cumsum(1)
        assert torch.allclose(rh["errors"], (path - d).norm(dim=-1).sum(-1), rtol=1e-9)
    short = receding_horizon_errors(p0, torch.zeros_like(p0), d, valid, V, 2.0, DT, horizon=1)["errors"]
    assert bool((short > b["upper"] * 1.05).all())        # a 0.7 m start offset: seeing one step ahead costs


def test_one_step_of_preview_from_rest_accelerates_flat_out_toward_a_far_target():
    """Horizon 1, target 1 m ahead, from rest: each step the velocity grows by a_f dt toward it, so the positions
    are a_f dt^2 (1, 3, 6, 10) while the target is out of reach."""
    d = torch.tensor([[1.0, 0.0]], dtype=torch.float64).expand(1, 4, 2)
    rh = receding_horizon_errors(torch.zeros(1, 2, dtype=torch.float64), torch.zeros(1, 2, dtype=torch.float64), d,
                                 torch.ones(1, 4, dtype=torch.bool), V, 2.0, DT, horizon=1)
    x = (DT * rh["velocity"].cumsum(1))[0, :, 0]
    assert torch.allclose(x, 2.0 * DT * DT * torch.tensor([1.0, 3.0, 6.0, 10.0], dtype=torch.float64), atol=1e-6)
    assert float(rh["errors"]) == pytest.approx(float((1 - x).sum()), abs=1e-9)


def test_extrapolating_a_straight_path_at_its_velocity_is_exact():
    """A path at constant velocity from the start: the window carried on at its last velocity is the path itself, so
    a one-step preview with the rest extrapolated reaches the floor; without extrapolation it does not."""
    t, speed = 40, 1.5
    d = torch.stack((DT * speed * torch.arange(1, t + 1.0, dtype=torch.float64), torch.zeros(t, dtype=torch.float64)),
                    -1)[None] + torch.tensor([0.0, 0.5], dtype=torch.float64)
    p0, valid = torch.zeros(1, 2, dtype=torch.float64), torch.ones(1, t, dtype=torch.bool)
    b = accel_tracking_bounds(p0, torch.zeros_like(p0), d, valid, V, 2.0, DT)
    carried = receding_horizon_errors(p0, torch.zeros_like(p0), d, valid, V, 2.0, DT, horizon=2, extrapolate=t)
    assert float(carried["errors"]) == pytest.approx(float(b["upper"]), rel=1e-4)
    bare = receding_horizon_errors(p0, torch.zeros_like(p0), d, valid, V, 2.0, DT, horizon=2)
    assert float(bare["errors"]) > 1.05 * float(b["upper"])


@pytest.mark.parametrize("field, horizon, extrapolate", [("horizon", 0, 0), ("horizon", -1, 0), ("horizon", True, 0),
                                                         ("horizon", 2.5, 0), ("extrapolate", 1, -1),
                                                         ("extrapolate", 1, 1.0)])
def test_a_bad_horizon_is_refused(field, horizon, extrapolate):
    p0, d = _circle(n=1, t=3)
    with pytest.raises(ValueError, match=f"{field} must be an int >= "):
        receding_horizon_errors(p0, torch.zeros_like(p0), d, torch.ones(1, 3, dtype=torch.bool), V, 2.0, DT, horizon,
                                extrapolate)


def test_the_receding_follower_refuses_what_the_floor_refuses():
    p0, d = _circle(n=1, t=3)
    valid = torch.ones(1, 3, dtype=torch.bool)
    with pytest.raises(ValueError, match="receding_horizon_errors: a start velocity exceeds"):
        receding_horizon_errors(p0, torch.tensor([[V + 1, 0.0]]), d, valid, V, 2.0, DT, 2)
    with pytest.raises(ValueError, match="receding_horizon_errors: shapes"):
        receding_horizon_errors(p0, torch.zeros(2, 2), d, valid, V, 2.0, DT, 2)
    with pytest.raises(ValueError, match="receding_horizon_errors: v_max, a_f and dt"):
        receding_horizon_errors(p0, torch.zeros_like(p0), d, valid, V, float("inf"), DT, 2)
