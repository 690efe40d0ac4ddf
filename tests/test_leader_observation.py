"""The paper's raw leader observation and what is read back from it."""
import math

import torch

from hhypidrl.observations import leader_raw_observation, leader_target


def test_the_target_read_back_is_the_one_observed():
    x, y, theta, v = torch.tensor([1.0, -3.0]), torch.tensor([2.0, 4.5]), torch.tensor([0.3, -2.0]), torch.zeros(2)
    target = torch.tensor([[4.0, 6.0], [-3.0, 4.5 - 2.0]])
    raw = leader_raw_observation(x, y, theta, v, target)
    assert torch.allclose(raw[:, 6], torch.tensor([5.0, 2.0]))                          # a 3-4-5 triangle; straight down
    assert torch.allclose(raw[:, 7], torch.tensor([math.atan2(4.0, 3.0) - 0.3, -math.pi / 2 + 2.0]))
    assert torch.allclose(leader_target(raw), target)
    assert torch.allclose(leader_target(raw[None].expand(3, 2, 8)), target.expand(3, 2, 2))
