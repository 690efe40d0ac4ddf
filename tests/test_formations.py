import math

import pytest
import torch

from hhypidrl.config import ConfigError, FollowerConfig, FormationConfig
from hhypidrl.formations import (FormationError, collisions, desired_positions, formation_offsets, named_offsets,
                                 sample_follower_positions, validate_offsets)


def test_triangle_and_line_are_spec_section_4():
    tri = formation_offsets(FormationConfig(name="triangle"))
    expect = torch.tensor([[-2.0, 0.0], [-3.0, math.sqrt(3)], [-3.0, -math.sqrt(3)]])
    torch.testing.assert_close(tri, expect)
    # F1, F2 sit 2 m from F0 at +-60 deg from the backward axis
    for k in (1, 2):
        d = tri[k] - tri[0]
        assert d.norm().item() == pytest.approx(2.0, abs=1e-6)
        assert abs(math.degrees(math.atan2(abs(d[1].item()), -d[0].item()))) == pytest.approx(60.0, abs=1e-4)
    torch.testing.assert_close(formation_offsets(FormationConfig(name="line")),
                               torch.tensor([[-2.0, 0.0], [-4.0, 0.0], [-6.0, 0.0]]))


@pytest.mark.parametrize("name", ["square", "rectangle", "v", "wedge", "diamond"])
def test_other_named_formations_are_valid_and_behind_the_leader(name):
    r = formation_offsets(FormationConfig(name=name))
    assert r.shape[1] == 2 and r.shape[0] >= 3
    assert (r[:, 0] < 0).all()


def test_user_list_any_n():
    r = formation_offsets(FormationConfig(offsets=((-1.5, 0.0),)))
    assert r.shape == (1, 2)
    r5 = formation_offsets(FormationConfig(offsets=tuple((-2.0 * (k + 1), 0.0) for k in range(5))))
    assert r5.shape == (5, 2)


@pytest.mark.parametrize("offsets, match", [
    ([[-2.0, 0.0], [-2.3, 0.0]], "closer than two follower radii"),
    ([[-0.5, 0.0]], "from the leader"),
    ([[-2.0, float("nan")]], "finite"),
    ([[-2.0, 0.0, 1.0]], "shape"),
    ([], "shape"),
])
def test_validation_errors(offsets, match):
    with pytest.raises(FormationError, match=match):
        validate_offsets(offsets)


def test_config_errors():
    with pytest.raises(ConfigError, match="FormationConfig.name"):
        FormationConfig(name="hexagon")
    with pytest.raises(ConfigError, match=r"offsets\[0\]"):
        FormationConfig(offsets=((1.0, 2.0, 3.0),))
    with pytest.raises(FormationError, match="unknown formation"):
        named_offsets("circle")


def test_desired_positions_rotate_with_leader():
    r = torch.tensor([[-2.0, 0.0], [0.0, 3.0]])
    p = desired_positions(torch.tensor([[1.0, 1.0]]), torch.tensor([math.pi / 2]), r)
    torch.testing.assert_close(p, torch.tensor([[[1.0, -1.0], [-2.0, 1.0]]]), atol=1e-6, rtol=0)


def test_spawn_within_disc_and_collision_free():
    g = torch.Generator().manual_seed(0)
    slots = desired_positions(torch.zeros(500, 2), torch.zeros(500), formation_offsets())
    p = sample_follower_positions(slots, torch.zeros(500, 2), FollowerConfig(), g)
    assert ((p - slots).norm(dim=-1) <= 1.0 + 1e-6).all()
    assert not collisions(p, torch.zeros(500, 2), FollowerConfig()).any()
    assert (p - slots).norm(dim=-1).mean() > 0.5  # uniform in the disc: mean radius 2/3
