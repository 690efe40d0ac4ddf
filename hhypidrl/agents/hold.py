"""Transitions between decisions, for a residual held for ``period`` steps (action repeat).

With :class:`hhypidrl.transforms.ResidualHold` the agents choose a residual only on decision steps
(``step_count % period == 0``). One learning sample is then one *decision*: its observation and
action, the discounted reward of the ``period`` steps it was held (fewer if the episode ends first),
the observation at the next decision, and ``steps_to_next_obs`` so that TorchRL's TD(0) target
discounts the bootstrap by ``gamma ** steps`` (``TD0Estimator`` reads that key).
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase


def decision_transitions(seq: TensorDictBase, decision: torch.Tensor, period: int, gamma: float,
                         new_from: int = 0) -> TensorDictBase:
    """Join each decision's held steps into one transition; ``seq [B, L]`` in time order per world.

    ``seq`` has ``observation``, ``action`` and ``("next", k)`` for ``observation``, ``reward [B, L, 1]``,
    ``done``, ``terminated``; ``decision [B, L]`` marks decision steps. A decision whose steps run past
    the end of ``seq`` is left out (the caller passes it again with the next batch); so is one whose last
    step lies before ``new_from`` (emitted with the previous batch). Returns a flat ``[M]`` tensordict.
    """
    b, length = seq.shape[:2]
    reward, done = seq.get(("next", "reward")), seq.get(("next", "done"))
    t = torch.arange(length, device=reward.device).expand(b, length)
    total = torch.zeros_like(reward)
    steps = torch.zeros_like(t)
    end = t.clone()
    alive = torch.ones_like(t, dtype=torch.bool)
    ended = torch.zeros_like(alive)
    rows = torch.arange(b, device=t.device).unsqueeze(-1).expand(b, length)
    for j in range(period):
        idx = (t + j).clamp(max=length - 1)
        take = alive & (t + j < length)
        total = total + torch.where(take.unsqueeze(-1), gamma ** j * reward[rows, idx], 0.0)
        steps = steps + take.long()
        end = torch.where(take, idx, end)
        stop = done[rows, idx][..., 0]
        ended = ended | (take & stop)
        alive = take & ~stop
    keep = decision & (ended | (steps == period)) & (end >= new_from)
    out = seq.select("observation", "action")[keep]
    nxt = seq.get("next")[rows[keep], end[keep]].select("observation", "done", "terminated")
    nxt.set("reward", total[keep])
    out.set("next", nxt)
    out.set("steps_to_next_obs", steps[keep].unsqueeze(-1))
    return out
