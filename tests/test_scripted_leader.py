import math

import pytest
import torch
from tensordict import TensorDict

from hhypidrl.agents.leader import make_leader_policy
from hhypidrl.agents.scripted import PursuitLeader


def _obs(v, psi):
    obs = torch.zeros(1, 8)
    obs[0, 3], obs[0, 7] = v / 3.0, psi / math.pi
    return TensorDict(observation=obs, batch_size=[1])


def test_pursuit_steers_two_psi_and_holds_cruise():
    a = PursuitLeader()(_obs(2.4, 0.1))["action"][0]
    assert a[0].item() == pytest.approx(0.0, abs=1e-6) and a[1].item() == pytest.approx(0.2 / (math.pi / 6), rel=1e-5)
    assert PursuitLeader()(_obs(0.0, 2.0))["action"][0].tolist() == pytest.approx([1.0, 1.0])


def test_turn_slowdown_lowers_the_speed_target():
    slow = PursuitLeader(turn_slowdown_floor=0.4)
    # at psi = pi/2 the target is 2.4 * 0.4 = 0.96 m/s: from 0.96 m/s no acceleration, from 2.4 full braking
    assert slow(_obs(0.96, math.pi / 2))["action"][0, 0].item() == pytest.approx(0.0, abs=1e-5)
    assert slow(_obs(2.4, math.pi / 2))["action"][0, 0].item() == -1.0
    with pytest.raises(ValueError, match="turn_slowdown_floor"):
        PursuitLeader(turn_slowdown_floor=1.5)


def test_make_leader_policy_kinds():
    assert isinstance(make_leader_policy("pursuit"), PursuitLeader)
    assert make_leader_policy("pursuit-slow").floor == 0.4
    with pytest.raises(ValueError, match="unknown leader"):
        make_leader_policy("teleport")
