"""Stable-Baselines3 models as TensorDict policies, so our evaluator (:mod:`hhypidrl.leader_eval`) scores them
on the same seeded episodes as our own agents. SB3 itself is only needed to build the model."""
from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase


class SB3Policy(TensorDictModuleBase):
    """Reads ``in_key [B, ...]``, writes ``out_key [B, ...]``: the model's deterministic action from SB3's
    public ``policy.predict`` (which also maps the squashed output onto the action ``Box``)."""

    def __init__(self, model, in_key="observation", out_key="action"):
        super().__init__()
        self.model = model
        self.in_keys, self.out_keys = [in_key], [out_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.in_keys[0])
        action, _ = self.model.policy.predict(obs.detach().cpu().numpy(), deterministic=True)
        tensordict.set(self.out_keys[0], torch.as_tensor(np.asarray(action, dtype=np.float32), device=obs.device))
        return tensordict
