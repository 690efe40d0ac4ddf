"""Prioritised experience replay for SAC, as SPEC §7 / paper Algorithm 1 describe it.

TorchRL's ``SACLoss`` already reads ``"priority_weight"`` and writes ``"td_error"``, but it (a)
weights the actor and temperature losses as well as the critic's, and (b) takes the priority from
the larger TD error of the two critics. The paper applies the importance weights to the critic
loss only and prioritises by critic 1's TD error; :class:`CriticWeightedSACLoss` changes exactly
those two things and nothing else. :func:`make_per_buffer` builds TorchRL's
``TensorDictPrioritizedReplayBuffer``; :class:`BetaSchedule` anneals the IS exponent.
"""
from __future__ import annotations

import torch
from torchrl.data import LazyTensorStorage, TensorDictPrioritizedReplayBuffer
from torchrl.objectives import SACLoss
from torchrl.objectives.utils import distance_loss


class CriticWeightedSACLoss(SACLoss):
    """``SACLoss`` with IS weights on the critic loss only and priority ``|delta_1|`` (critic 1)."""

    def _maybe_get_priority_weight(self, tensordict):
        return None

    def qvalue_v2_loss(self, tensordict):
        weights = None
        if self.use_prioritized_weights in (True, "auto"):
            weights = tensordict.get(self.tensor_keys.priority_weight, None)
        target_value = self._compute_target_v2(tensordict)
        expanded = self._vmap_qnetworkN0(tensordict.select(*self.qvalue_network.in_keys, strict=False),
                                         self.qvalue_network_params)
        pred_val = expanded.get(self.tensor_keys.state_action_value).squeeze(-1)
        loss_qval = distance_loss(pred_val, target_value.expand_as(pred_val), loss_function=self.loss_function).sum(0)
        loss_qval = self._reduce_loss(loss_qval, tensordict=tensordict, weights=weights)
        return loss_qval, {"td_error": (pred_val[0] - target_value).abs().detach()}


def make_per_buffer(capacity: int, batch_size: int, *, alpha: float = 0.6, beta: float = 0.4, eps: float = 1e-6,
                    device=None) -> TensorDictPrioritizedReplayBuffer:
    """Proportional PER: ``P(i) ~ (|delta_i| + eps)^alpha``, IS weights ``(N P(i))^-beta`` normalised
    to max 1; new items enter with the current maximum priority."""
    return TensorDictPrioritizedReplayBuffer(alpha=alpha, beta=beta, eps=eps, priority_key="td_error",
                                             storage=LazyTensorStorage(capacity, device=device or "cpu"),
                                             batch_size=batch_size)


class BetaSchedule:
    """Linear annealing of the IS exponent from ``start`` to ``end`` over ``steps`` updates."""

    def __init__(self, start: float = 0.4, end: float = 1.0, steps: int = 100_000):
        if not 0.0 <= start <= end <= 1.0:
            raise ValueError(f"BetaSchedule needs 0 <= start <= end <= 1, got start={start}, end={end}")
        if steps < 1:
            raise ValueError(f"BetaSchedule.steps must be >= 1, got {steps}")
        self.start, self.end, self.steps = start, end, steps

    def __call__(self, update: int) -> float:
        return self.start + (self.end - self.start) * min(1.0, update / self.steps)

    def apply(self, buffer: TensorDictPrioritizedReplayBuffer, update: int) -> float:
        beta = self(update)
        buffer.sampler.beta = beta
        return beta


def sample_and_update(buffer: TensorDictPrioritizedReplayBuffer, update_fn) -> dict[str, torch.Tensor]:
    """Sample a batch, run ``update_fn(batch)`` (which writes ``"td_error"``), refresh the priorities."""
    batch = buffer.sample()
    losses = update_fn(batch)
    buffer.update_tensordict_priority(batch)
    return losses
