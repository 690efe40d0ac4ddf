"""Building the environments' output tensordicts without per-leaf validation."""
from __future__ import annotations

import torch
from tensordict import TensorDict


def fast_tensordict(source: dict, batch_size: torch.Size, device) -> TensorDict:
    """A ``TensorDict`` from tensors (nested ``dict`` values become sub-tensordicts of the same batch size).

    The environments build every value themselves, on ``device`` and with the right leading shape, so
    the per-leaf checks and device moves of the public constructor (about 20x the cost at our sizes,
    measured in docs/performance.md) are skipped.
    """
    return TensorDict._new_unsafe(source, batch_size=batch_size, device=device)
