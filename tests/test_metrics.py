import torch

from hhypidrl.metrics import episode_metrics, formation_mean_errors, position_errors, spacing_errors, summarize


def test_position_and_spacing_errors_known_values():
    r = torch.tensor([[-2.0, 0.0], [-4.0, 0.0], [-6.0, 0.0]])
    p = torch.tensor([[[-2.0, 0.0], [-4.0, 0.0], [-6.0, 0.0]]])
    assert spacing_errors(p, r).abs().max() == 0
    # move the middle follower 1 m sideways: d01 = d12 = sqrt(5)
    p2 = p.clone()
    p2[0, 1, 1] = 1.0
    s = spacing_errors(p2, r)[0]
    d = 5 ** 0.5 - 2
    torch.testing.assert_close(s, torch.tensor([d / 2, d, d / 2]))
    e = position_errors(p2, p)
    torch.testing.assert_close(e, torch.tensor([[0.0, 1.0, 0.0]]))
    m_pos, m_sp = formation_mean_errors(e, s.unsqueeze(0))
    torch.testing.assert_close(m_pos, torch.tensor([1 / 3]))
    torch.testing.assert_close(m_sp, torch.tensor([2 * d / 3]))
    assert spacing_errors(torch.zeros(2, 1, 2), r[:1]).abs().max() == 0


def test_episode_metrics_synthetic():
    # ep 0: 10 steps, error 1.0 for 7 then 0.2 for the last 3 (30 %) -> success
    # ep 1: 4 steps (padded to 10), error 0.3 everywhere but collided -> fail
    # ep 2: 10 steps, last step's error 2.0 -> tail mean (0.2+0.2+2)/3 > 0.5 -> fail
    pos = torch.zeros(3, 10)
    pos[0, :7], pos[0, 7:] = 1.0, 0.2
    pos[1, :4], pos[1, 4:] = 0.3, 99.0
    pos[2, :], pos[2, -1] = 0.2, 2.0
    sp = torch.full((3, 10), 0.1)
    valid = torch.ones(3, 10, dtype=torch.bool)
    valid[1, 4:] = False
    m = episode_metrics(pos, sp, valid, torch.tensor([True, True, True]), torch.tensor([False, True, False]))
    torch.testing.assert_close(m["avg_pos_err"], torch.tensor([0.76, 0.3, 0.38]))
    torch.testing.assert_close(m["avg_dist_err"], torch.full((3,), 0.1))
    assert m["success"].tolist() == [True, False, False]
    assert m["steps"].tolist() == [10, 4, 10]
    not_reached = episode_metrics(pos[:1], sp[:1], valid[:1], torch.tensor([False]), torch.tensor([False]))
    assert not not_reached["success"].item()
    s = summarize(m)
    assert s["episodes"] == 3 and abs(s["success_rate"] - 1 / 3) < 1e-9
    assert s["success_rate_ci95_low"] < 1 / 3 < s["success_rate_ci95_high"]
    assert abs(s["avg_pos_err"] - (0.76 + 0.3 + 0.38) / 3) < 1e-6 and s["avg_pos_err_ci95"] > 0
