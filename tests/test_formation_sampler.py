"""The seeded random-formation sampler (issue 21): geometry it promises, seeds, disjoint splits, clear errors."""
import math

import pytest
import torch

from hhypidrl.config import ConfigError, FollowerConfig, FormationConfig, RandomFormationConfig
from hhypidrl.formation_sampler import SPLIT_SEEDS, random_formation, random_formations, sample_offsets
from hhypidrl.formations import FormationError, formation_offsets, pairwise_distances


def test_every_formation_keeps_the_promised_geometry():
    cfg = RandomFormationConfig()
    sizes = []
    for f in random_formations(300, "train", cfg):
        r = torch.tensor(f.offsets, dtype=torch.float64)
        n = r.shape[0]
        sizes.append(n)
        d = r.norm(dim=-1)
        assert ((d >= cfg.min_distance - 1e-3) & (d <= cfg.max_distance + 1e-3)).all()
        off_behind = torch.rad2deg(torch.atan2(r[:, 1], -r[:, 0]).abs())       # 0 = straight behind the leader
        assert (off_behind <= cfg.max_bearing_deg + 0.05).all()
        if n > 1:   # rounded to 1 mm: a pair may lose up to sqrt(2) mm of its separation
            assert (pairwise_distances(r) + torch.eye(n) * 1e9).min() >= cfg.min_separation - 1.5e-3
        formation_offsets(f)                                                    # a valid user formation
    assert set(sizes) == set(range(cfg.n_min, cfg.n_max + 1))
    counts = torch.bincount(torch.tensor(sizes))[cfg.n_min:]
    assert counts.min() > 300 / 5 * 0.6                                         # N uniform over 2 … 6


def test_slots_are_uniform_in_area_over_the_sector():
    """The share of slots within the median radius of the annulus, ``sqrt((r0^2 + r1^2) / 2)``, is one half."""
    cfg = RandomFormationConfig(n_min=1, n_max=1)
    g = torch.Generator().manual_seed(5)
    d = torch.stack([sample_offsets(1, cfg, g)[0] for _ in range(2000)]).norm(dim=-1)
    median = math.sqrt((cfg.min_distance ** 2 + cfg.max_distance ** 2) / 2)
    assert abs(float((d < median).double().mean()) - 0.5) < 0.04                # 3.6 sigma of a binomial(2000)


def test_seeded_and_the_splits_are_disjoint():
    assert random_formations(6) == random_formations(6)
    assert random_formation(3) == random_formations(6)[3]                       # independent of how many are drawn
    train = {f.offsets for f in random_formations(200, "train")}
    held = {f.offsets for f in random_formations(200, "held-out")}
    assert not train & held and len(train) == 200 and len(held) == 200
    assert SPLIT_SEEDS["held-out"] - SPLIT_SEEDS["train"] >= 200


@pytest.mark.parametrize("make, needle", [
    (lambda: RandomFormationConfig(n_min=0), "RandomFormationConfig.n_min = 0 is outside the allowed range [1, 16]"),
    (lambda: RandomFormationConfig(n_min=4, n_max=3), "RandomFormationConfig.n_min = 4 is above n_max = 3"),
    (lambda: RandomFormationConfig(min_separation=math.nan), "RandomFormationConfig.min_separation must be a finite"),
    (lambda: RandomFormationConfig(min_distance=5.0, max_distance=3.0), "min_distance = 5.0 is above max_distance"),
    (lambda: RandomFormationConfig(n_min=2.5), "RandomFormationConfig.n_min must be an int"),
    (lambda: random_formation(0, cfg=RandomFormationConfig(min_distance=0.3)),
     "min_distance = 0.3 m is inside the follower-leader collision distance"),
    (lambda: random_formation(0, cfg=RandomFormationConfig(min_separation=0.2)),
     "min_separation = 0.2 m is below two follower radii"),
    (lambda: random_formation(0, cfg=RandomFormationConfig(n_min=16, n_max=16, max_distance=3.0, tries=50)),
     "no room for slot"),
    (lambda: random_formation(-1), "formation index k = -1 is outside"),
    (lambda: random_formation(0, split="test"), "unknown split 'test'"),
    (lambda: formation_offsets(FormationConfig(offsets=((-2.0, 0.0), (-2.1, 0.0)))), "closer than two follower radii"),
    (lambda: formation_offsets(FormationConfig(offsets=((0.1, 0.0),))), "inside the follower-leader collision"),
    (lambda: formation_offsets(FormationConfig(offsets=((math.nan, 0.0),))), "must be finite"),
])
def test_bad_sampling_input_is_one_clear_error(make, needle):
    with pytest.raises((ConfigError, FormationError, ValueError)) as info:
        make()
    assert needle in str(info.value) and "\n" not in str(info.value)


def test_a_follower_of_another_size_is_respected():
    big = FollowerConfig(radius=0.9, collide_leader=2.0)
    with pytest.raises(FormationError, match="below two follower radii"):
        random_formation(0, cfg=RandomFormationConfig(min_separation=1.5), follower=big)
    f = random_formation(0, cfg=RandomFormationConfig(min_separation=2.0), follower=big)
    assert formation_offsets(f, big).shape[-1] == 2
