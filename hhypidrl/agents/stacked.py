"""``N`` independent linear layers applied along an agent dimension as one batched matrix multiply.

:class:`StackedLinear` is a ``layer_class`` for TorchRL's ``MLP``: ``MLP(..., layer_class=StackedLinear,
layer_kwargs={"n_agents": N})`` is ``N`` independent MLPs of the same shape, input ``[*, N, in]``, output
``[*, N, out]``, with parameters ``[N, ...]`` under the same names as one MLP's (so a stacked state is the
per-agent states stacked). It does what ``MultiAgentMLP(share_params=False)`` does with one ``baddbmm``
per layer instead of a ``vmap`` and a parameter swap (``to_module``) per call, which is most of the
fixed cost of a small update (docs/performance.md, "Team learner").
"""
from __future__ import annotations

import math

import torch
from torch import nn


class StackedLinear(nn.Module):
    """``y[..., i, :] = x[..., i, :] @ weight[i].T + bias[i]`` for each agent ``i``; ``nn.Linear``'s init per agent."""

    def __init__(self, in_features: int, out_features: int, bias: bool = True, device=None, dtype=None, *,
                 n_agents: int):
        super().__init__()
        self.in_features, self.out_features, self.n_agents = in_features, out_features, n_agents
        bound = 1.0 / math.sqrt(in_features)
        kw = {"device": device, "dtype": dtype}
        self.weight = nn.Parameter(torch.empty(n_agents, out_features, in_features, **kw).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(n_agents, out_features, **kw).uniform_(-bound, bound)) if bias else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-2] != self.n_agents:
            raise ValueError(f"StackedLinear expects shape[-2] = {self.n_agents} agents, got {tuple(x.shape)}")
        lead = x.shape[:-2]
        h = x.reshape(-1, self.n_agents, self.in_features).transpose(0, 1)           # [N, M, in]
        w = self.weight.transpose(-1, -2)
        y = torch.bmm(h, w) if self.bias is None else torch.baddbmm(self.bias.unsqueeze(-2), h, w)
        return y.transpose(0, 1).reshape(*lead, self.n_agents, self.out_features)

    def extra_repr(self) -> str:
        return f"n_agents={self.n_agents}, in_features={self.in_features}, out_features={self.out_features}"


def stacked_layers(n_agents: int | None) -> dict:
    """``MLP`` keyword arguments for ``n_agents`` stacked networks (none: one plain network)."""
    return {} if n_agents is None else {"layer_class": StackedLinear, "layer_kwargs": {"n_agents": n_agents}}
