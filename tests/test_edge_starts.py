"""Edge-facing starts (``LeaderConfig.edge_start_share``): the stress distribution of the hard starts of a leader
under its followers' acceleration limit, checked against the geometry recomputed here."""
import math

import pytest
import torch

from hhypidrl.config import ConfigError, LeaderConfig, LeaderEnvConfig, LeaderSACConfig, WorldConfig
from hhypidrl.envs import AckermannNavEnv
from hhypidrl.spawn import sample_start_and_target
from hhypidrl.training.leader import collection_config

WORLD = WorldConfig()


def draw(robot: LeaderConfig, n: int = 4000, seed: int = 3):
    return sample_start_and_target(n, WORLD, robot, torch.Generator().manual_seed(seed))


def test_a_share_of_zero_draws_nothing_more():
    """With the share 0 the band and cone are never read and no extra number is drawn: the same worlds as the
    paper's rule, and the generator ends in the same state."""
    g0, g1 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    a = sample_start_and_target(500, WORLD, LeaderConfig(), g0)
    b = sample_start_and_target(500, WORLD, LeaderConfig(edge_start_band=3.0, edge_start_cone=0.2), g1)
    for x, y in zip(a, b):
        assert torch.equal(x, y)
    assert torch.equal(torch.rand(4, generator=g0), torch.rand(4, generator=g1))


@pytest.mark.parametrize("band,cone_deg", [(0.5, 85.0), (1.6, 30.0)])
def test_edge_facing_geometry(band, cone_deg):
    """Every start lies in the spawn area within ``band`` of its border, heads within ``cone`` of the nearest edge's
    outward normal, and has its target in the spawn area, behind it and ``min_start_target_dist`` away."""
    robot = LeaderConfig(edge_start_share=1.0, edge_start_band=band, edge_start_cone=math.radians(cone_deg))
    start, target, heading = draw(robot)
    m, w, h = robot.spawn_margin, WORLD.width, WORLD.height
    for p in (start, target):
        assert (p >= m).all() and (p[:, 0] <= w - m).all() and (p[:, 1] <= h - m).all()
    x, y = start.double().unbind(-1)
    gaps = torch.stack((x - m, w - m - x, y - m, h - m - y), -1)
    near, side = gaps.min(-1)
    assert near.max() <= band + 1e-5
    normal = torch.tensor([math.pi, 0.0, -math.pi / 2, math.pi / 2], dtype=torch.float64)[side]
    off = torch.remainder(heading.double() - normal + math.pi, 2 * math.pi) - math.pi
    assert off.abs().max() <= math.radians(cone_deg) + 1e-5
    assert off.abs().max() > 0.9 * math.radians(cone_deg)              # the whole cone is drawn, not only its axis
    assert (heading >= -math.pi).all() and (heading < math.pi).all()
    rel = (target - start).double()
    assert (rel.norm(dim=-1) >= robot.min_start_target_dist - 1e-5).all()
    assert (rel[:, 0] * torch.cos(heading.double()) + rel[:, 1] * torch.sin(heading.double()) < 0).all()
    assert set(side.tolist()) == {0, 1, 2, 3}


def test_a_share_between_draws_that_share_of_edge_facing_worlds():
    """Share 0.3 of 4000 worlds: the edge-facing ones (within 0.5 m of the border, heading out) make up 0.3 plus the
    few uniform ones that happen to look alike; far fewer without the option."""
    def facing(robot):
        start, target, heading = draw(robot)
        x, y = start.unbind(-1)
        near = torch.stack((x - 2, 18 - x, y - 2, 18 - y), -1).min(-1).values <= 0.5
        rel = target - start
        behind = rel[:, 0] * torch.cos(heading) + rel[:, 1] * torch.sin(heading) < 0
        return (near & behind).double().mean().item()
    base = facing(LeaderConfig())
    share = facing(LeaderConfig(edge_start_share=0.3))
    sd = math.sqrt(0.3 * 0.7 / 4000)
    assert base < 0.1
    assert abs(share - (0.3 + 0.7 * base)) < 4 * sd + 0.01


def test_env_resets_and_bad_values():
    env = AckermannNavEnv(LeaderEnvConfig(robot=LeaderConfig(edge_start_share=1.0)), batch_size=[64], seed=0)
    x, y = env.reset()["pose"][:, :2].unbind(-1)
    assert (torch.stack((x - 2, 18 - x, y - 2, 18 - y), -1).min(-1).values <= 0.5 + 1e-5).all()
    with pytest.raises(ConfigError, match=r"LeaderConfig.edge_start_share = 1.5 is outside the allowed range"):
        LeaderConfig(edge_start_share=1.5)
    with pytest.raises(ConfigError, match=r"LeaderConfig.edge_start_cone = 2.0 is outside the allowed range"):
        LeaderConfig(edge_start_cone=2.0)


def test_collection_config_applies_the_training_share_only():
    env_cfg = LeaderEnvConfig()
    assert collection_config(env_cfg, LeaderSACConfig()) is env_cfg
    both = collection_config(env_cfg, LeaderSACConfig(train_edge_start_share=0.25, train_spawn_margin=1.5))
    assert both.robot.edge_start_share == 0.25 and both.robot.spawn_margin == 1.5
    assert env_cfg.robot.edge_start_share == 0.0
