import math

import pytest
import torch

from hhypidrl.config import LeaderConfig, LeaderRewardConfig
from hhypidrl.rewards import (leader_align_reward, leader_dist_reward, leader_potential, leader_reward_terms,
                              leader_speed_reward, leader_steer_reward)

CFG, ROBOT = LeaderRewardConfig(), LeaderConfig()
t = lambda *v: torch.tensor(v, dtype=torch.float64)  # noqa: E731


def test_distance_and_alignment_terms():
    assert leader_dist_reward(t(0.0, 5.0), CFG).tolist() == pytest.approx([10.0, 10 * math.exp(-1.0)])
    assert leader_align_reward(t(0.0, math.pi / 2, -math.pi / 2, math.pi), CFG).tolist() == \
        pytest.approx([8.0, 4.0, 4.0, 0.0])


@pytest.mark.parametrize("v, expected", [
    (0.0, -50.0), (0.05, -50.0),         # stopped
    (0.1, -5.0), (0.2, -5.0), (0.3, -5.0),   # slow band [0.1, 0.1 v_max] = [0.1, 0.3]
    (0.5, 0.0),                          # open band (0.3, 0.9): the paper gives nothing
    (0.9, 0.45), (1.5, 0.75), (2.4, 1.2),     # good band [0.9, 2.4]: 0.5 v
    (2.7, 0.0), (3.0, 0.0),              # open band above 0.8 v_max
])
def test_speed_bands(v, expected):
    assert float(leader_speed_reward(t(v), CFG, ROBOT)) == pytest.approx(expected)


def test_steer_reward():
    assert float(leader_steer_reward(t(0.3), t(0.1), CFG)) == pytest.approx(-0.2)


def _terms(mode="paper", dist=3.0, psi=0.0, v=1.5, phi=0.1, phi_prev=0.0, dist_prev=3.2, psi_prev=0.1,
           reached=False, out=False):
    cfg = LeaderRewardConfig(mode=mode)
    return {k: float(x) for k, x in leader_reward_terms(
        dist=t(dist), psi=t(psi), v=t(v), phi=t(phi), phi_prev=t(phi_prev), dist_prev=t(dist_prev),
        psi_prev=t(psi_prev), reached=torch.tensor([reached]), out_of_bounds=torch.tensor([out]),
        cfg=cfg, robot=ROBOT).items()}


def test_paper_total_at_a_hand_computed_state():
    terms = _terms()
    expected = 10 * math.exp(-0.6) + 8.0 + 0.75 - 0.1 - 0.2
    assert sum(terms.values()) == pytest.approx(expected)
    assert terms["reach"] == 0.0 and terms["boundary"] == 0.0


def test_reach_bonus_and_boundary_penalty():
    assert _terms(dist=0.4, reached=True)["reach"] == 1000.0
    cfg_terms = leader_reward_terms(dist=t(5.0), psi=t(0.0), v=t(1.0), phi=t(0.0), phi_prev=t(0.0),
                                    dist_prev=t(5.0), psi_prev=t(0.0), reached=torch.tensor([False]),
                                    out_of_bounds=torch.tensor([True]),
                                    cfg=LeaderRewardConfig(boundary_penalty=-100.0), robot=ROBOT)
    assert float(cfg_terms["boundary"]) == -100.0


def test_potential_form_is_gamma_phi_next_minus_phi():
    terms = _terms(mode="potential")
    phi_next = float(leader_dist_reward(t(3.0), CFG) + leader_align_reward(t(0.0), CFG))
    phi_now = float(leader_potential(t(3.2), t(0.1), CFG))
    assert terms["dist"] + terms["align"] == pytest.approx(0.99 * phi_next - phi_now)
    # terminal states have zero potential
    terminal = _terms(mode="potential", dist=0.4, reached=True)
    assert terminal["dist"] + terminal["align"] == pytest.approx(-float(leader_potential(t(3.2), t(0.1), CFG)))


def test_potential_shaping_does_not_pay_for_loitering():
    """Circling at a fixed distance earns the paper's ~17 per step, but a non-positive shaped reward."""
    dist, psi = t(1.0), t(0.2)
    paper = float(leader_potential(dist, psi, CFG))
    shaped = _terms(mode="potential", dist=1.0, psi=0.2, dist_prev=1.0, psi_prev=0.2)
    assert paper > 15
    assert shaped["dist"] + shaped["align"] == pytest.approx(-(1 - 0.99) * paper)
