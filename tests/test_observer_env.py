"""The disturbance observer inside FormationEnv (issue 20 item 2): nothing changes without disturbances, and the
followers' own drift and gain error stop costing slot error once it has learned them."""
from __future__ import annotations

import pytest
import torch

from hhypidrl.config import ConfigError, ControlConfig, DisturbanceConfig, FormationEnvConfig
from hhypidrl.envs.formation import FormationEnv
from hhypidrl.follower_eval import controller_config


def _env(disturbance: DisturbanceConfig, observer: bool, seed: int = 5, batch: int = 16, **control) -> FormationEnv:
    cfg = FormationEnvConfig()
    ctl = controller_config("ff+pd", cfg.control).replace(ff_source="intent", disturbance_observer=observer,
                                                          observer_lag_tau=disturbance.lag_tau, **control)
    return FormationEnv(cfg.replace(disturbance=disturbance, control=ctl), batch_size=[batch], seed=seed)


def _errors(env: FormationEnv, steps: int) -> list[torch.Tensor]:
    """Per-step follower position errors ``[B, N]`` (true slots), and the rollout's last tensordict."""
    td, out = env.reset(), []
    for _ in range(steps):
        td["followers", "action"] = torch.zeros(env.batch_size[0], env.n_followers, 2)
        td = env.step(td)["next"]
        alive = ~td["done"].squeeze(-1)
        out.append((td["followers", "position_error"][..., 0], alive))
    return out, td


def test_observer_without_disturbances_changes_nothing():
    (plain, _), (obs, td) = _errors(_env(DisturbanceConfig(), False), 40), _errors(_env(DisturbanceConfig(), True), 40)
    for (a, _), (b, _) in zip(plain, obs):
        assert torch.allclose(a, b, atol=1e-5)
    theta = td["followers", "observer_theta"]
    assert torch.allclose(theta, torch.tensor([1.0, 0.0, 0.0]).expand_as(theta), atol=1e-5)


@pytest.mark.parametrize("dist", [DisturbanceConfig(drift_speed=0.3), DisturbanceConfig(gain_spread=0.1),
                                  DisturbanceConfig(drift_speed=0.3, gain_spread=0.1, lag_tau=0.15)])
def test_observer_removes_the_followers_own_disturbances(dist):
    """Late in the episodes (steps 30-40, worlds still running), what the disturbance adds to the error of the
    undisturbed run on the same episodes falls to under a third with the observer; and with drift the estimate
    finds it (``|w_hat|`` near 0.3 m/s)."""
    def late(d, observer):
        errs, td = _errors(_env(d, observer), 40)
        vals = [e[alive].mean() for e, alive in errs[30:] if alive.any()]
        return float(torch.stack(vals).mean()), td
    base, _ = late(DisturbanceConfig(), False)
    without, _ = late(dist, False)
    with_obs, td = late(dist, True)
    assert without - base > 0.01
    assert with_obs - base < (without - base) / 3, (with_obs, without, base)
    if dist.drift_speed:
        w_hat = td["followers", "observer_theta"][..., 1:].norm(dim=-1)
        assert (w_hat - dist.drift_speed).abs().median() < 0.03


def test_bad_observer_fields_name_themselves():
    with pytest.raises(ConfigError, match="observer_forgetting"):
        ControlConfig(observer_forgetting=0.2)
    with pytest.raises(ConfigError, match="observer_lag_tau"):
        ControlConfig(observer_lag_tau=-1.0)
