"""The formation-general residual (issue 21): one actor and one pair of critics shared by every follower of every
formation, on the formation-general observation (11 values, any ``N``).

A follower's transition means the same whatever formation it rides in (its slot is in its observation), so the
learner keeps *one* prioritised buffer of per-follower transitions from all formations (:class:`SharedResidual`),
and one SAC learner (TorchRL ``SACLoss`` as :class:`~.per.CriticWeightedSACLoss`, ``SoftUpdate``) steps on it. The
reward is each follower's own (SPEC §7); the temperature is one. :class:`SharedFollowerPolicy` acts for all
followers of a formation env at once (the actor broadcasts over ``[B, N]``).
"""
from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase

from .followers import GROUP, SHIPPED_FOLLOWERS, FollowerPolicy, scale_last_layer
from .per import BetaSchedule, CriticWeightedSACLoss, make_per_buffer
from .sac import make_actor, make_sac_agent

ACT_DIM = 2
KEYS = ("observation", "action", ("next", "observation"), ("next", "reward"), ("next", "done"),
        ("next", "terminated"), ("next", "collision"))


class SharedFollowerPolicy(FollowerPolicy):
    """The shared actor on ``(followers, "observation") [B, N, 11]`` -> ``(followers, "action") [B, N, 2]``: one set of
    weights for every follower, so it fits any formation (:meth:`mismatch` is always ``None``)."""

    observation = "general"

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get((self.group, "observation"))
        out = self.actors[0](TensorDict(observation=obs, batch_size=obs.shape[:-1]))
        tensordict.set((self.group, "action"), out.get("action"))
        return tensordict

    def mismatch(self, env_cfg) -> str | None:
        return None


class SharedResidual:
    """One SAC learner and one prioritised buffer for the followers of every formation (module docstring).

    ``extend`` takes the ``[M, T]`` batches of :class:`~hhypidrl.envs.follower_rows.FollowerRows` (rows are followers).
    With ``terminal_key="collision"`` only a collision ends a follower's value (as for the specialists:
    ``FollowerSACConfig.bootstrap_leader_end``)."""

    def __init__(self, obs_dim: int, *, hidden: int = 256, gamma: float = 0.8, tau: float = 0.005,
                 actor_lr: float = 3e-5, critic_lr: float = 3e-4, alpha_lr: float = 3e-4, alpha_init: float = 1.0,
                 target_entropy: float = -1.5, batch_size: int = 256, buffer_size: int = 1_000_000,
                 per_alpha: float = 0.6, beta: BetaSchedule | None = None, per_eps: float = 1e-6,
                 actor_init_scale: float = 0.01, critic: str = "mlp", terminal_key: str | None = "collision",
                 device=None):
        self.obs_dim, self.gamma, self.terminal_key = obs_dim, gamma, terminal_key
        self.beta = beta or BetaSchedule()
        self.agent = make_sac_agent(obs_dim, ACT_DIM, hidden=hidden, gamma=gamma, tau=tau, actor_lr=actor_lr,
                                    critic_lr=critic_lr, alpha=alpha_init, learn_alpha=True, alpha_lr=alpha_lr,
                                    target_entropy=target_entropy, critic=critic, loss_cls=CriticWeightedSACLoss,
                                    device=device)
        if actor_init_scale != 1.0:
            scale_last_layer(self.agent.actor, actor_init_scale)
        self.buffer = make_per_buffer(buffer_size, batch_size, alpha=per_alpha, beta=self.beta.start, eps=per_eps,
                                      device=device)
        self.policy = SharedFollowerPolicy([self.agent.actor])

    @property
    def actor(self):
        """The actor on root ``"observation"`` -> ``"action"`` (what acts in :class:`FollowerRows`)."""
        return self.agent.actor

    def extend(self, batch: TensorDictBase) -> None:
        flat = batch.reshape(-1).select(*KEYS)
        if self.terminal_key is not None:
            flat.set(("next", "terminated"), flat.get(("next", self.terminal_key)).clone())
        self.buffer.extend(flat.exclude(("next", "collision")))

    def update(self, step: int, *, critic_only: bool = False) -> dict[str, torch.Tensor]:
        """One optimisation step on a prioritised minibatch; its priorities are refreshed right after."""
        self.beta.apply(self.buffer, step)
        batch = self.buffer.sample()
        losses = self.agent.update(batch, critic_only=critic_only)
        self.buffer.update_tensordict_priority(batch)
        return losses

    def init_critics_from_data(self) -> float:
        """Start the critics at ``mean(reward) / (1 - gamma)`` of the stored data."""
        level = float(self.buffer[: len(self.buffer)]["next", "reward"].mean()) / (1.0 - self.gamma)
        self.agent.set_critic_bias(level)
        return level

    def actor_state(self) -> dict[str, torch.Tensor]:
        return {k: v.detach().cpu() for k, v in self.agent.actor.state_dict().items()}

    def state_dict(self) -> dict:
        return {"agent": self.agent.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.agent.load_state_dict(state["agent"])


#: what ``--followers general`` stands for until the recipe knows its disturbance (:func:`resolve_general`)
GENERAL = "general"


def shipped_general_path(disturbance: str = "nominal", link: str = "") -> Path:
    """Where the shipped formation-general residual lives: ``assets/followers_general.pt``; the one trained for a
    disturbance preset other than ``nominal`` has its name appended (``followers_general_disturbed.pt``), the one
    trained on a link stack its tag too (``followers_general_disturbed_kalman_plan_dob.pt``,
    :func:`~.followers.link_tag`)."""
    suffix = ("" if disturbance == "nominal" else f"_{disturbance}") + link
    return SHIPPED_FOLLOWERS / f"followers_general{suffix}.pt"


def resolve_general(path, disturbance: str = "nominal", link: str = ""):
    """``path`` as given, or for :data:`GENERAL` the shipped formation-general residual for ``disturbance`` and the
    link stack ``link``: the one trained for both where one is shipped, else the nominal one. On a link stack the one
    trained for ``disturbance`` without it is never taken: it learnt to lead its slots for the delay, which the stack
    already undoes (0.186 m against the nominal one's 0.047 m on the triangle under ``disturbed``, docs/link.md)."""
    if path != GENERAL:
        return path
    own = shipped_general_path(disturbance, link)
    return own if own.exists() else shipped_general_path()


def shared_policy_state(learner: SharedResidual, *, hidden: int, env_config, meta: dict | None = None) -> dict:
    """The follower-policy file of a shared residual: the layout of a specialist's (one actor), marked ``shared``."""
    return {"actors": [learner.actor_state()], "hidden": hidden, "obs_dim": learner.obs_dim, "shared": True,
            "observation": "general", "env_config": env_config.to_dict(), "meta": meta or {}}


def shared_policy(state: dict, device=None) -> SharedFollowerPolicy:
    """:class:`SharedFollowerPolicy` from a verified policy file's contents (:func:`~.followers.load_follower_policy`)."""
    if len(state["actors"]) != 1:
        raise ValueError(f"a shared follower policy holds one actor, this one {len(state['actors'])}")
    actor = make_actor(state["obs_dim"], ACT_DIM, state["hidden"], device=device)
    actor.load_state_dict(state["actors"][0])
    return SharedFollowerPolicy([actor.eval()], env_config=state.get("env_config"))


__all__ = ["SharedFollowerPolicy", "SharedResidual", "shared_policy", "shared_policy_state", "shipped_general_path", "GENERAL", "resolve_general",
           "GROUP"]
