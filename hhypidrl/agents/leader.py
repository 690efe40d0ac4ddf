"""The leader's policy: building it, saving it small, and loading the one shipped with the package."""
from __future__ import annotations

from pathlib import Path

from torchrl.modules import ProbabilisticActor

from ..checkpoints import load_checkpoint
from ..config import LeaderEnvConfig
from ..observations import leader_obs_dim
from .sac import make_actor

LEADER_OBS_DIM, LEADER_ACT_DIM = 8, 2
SHIPPED_LEADER = Path(__file__).resolve().parent.parent / "assets" / "leader.pt"


def leader_policy_state(actor: ProbabilisticActor, *, hidden: int, env_config: LeaderEnvConfig,
                        meta: dict | None = None) -> dict:
    """A small, self-describing policy file: actor weights, width, the env config it was trained on."""
    return {"actor": {k: v.detach().cpu() for k, v in actor.state_dict().items()}, "hidden": hidden,
            "env_config": env_config.to_dict(), "meta": meta or {}}


def _policy_state(path: str | Path | None, hint: str = "") -> dict:
    path = Path(path) if path is not None else SHIPPED_LEADER
    state = load_checkpoint(path, "leader", hint=hint)
    return state["policy"] if "policy" in state else state


def load_leader_policy(path: str | Path | None = None, device=None) -> ProbabilisticActor:
    """Load a leader actor (reads normalised ``"observation" [B, 8]``, or ``[B, 11]`` if it was trained with
    ``feasibility.observe``; writes ``"action" [B, 2]``).

    Without ``path`` the checkpoint shipped in ``hhypidrl/assets/leader.pt`` is used. The actor acts
    deterministically (``tanh(loc)``) unless an exploration type is set around the call.
    """
    state = _policy_state(path, hint="train one with recipes/sac_leader.py")
    observe = LeaderEnvConfig.from_dict(state["env_config"]).feasibility.observe
    actor = make_actor(leader_obs_dim(observe), LEADER_ACT_DIM, state["hidden"], device=device)
    actor.load_state_dict(state["actor"])
    return actor.eval()


def load_leader_env_config(path: str | Path | None = None) -> LeaderEnvConfig:
    """The env config a leader checkpoint was trained with (its ``feasibility`` included)."""
    return LeaderEnvConfig.from_dict(_policy_state(path)["env_config"])


LEADER_KINDS = ("shipped", "pursuit", "pursuit-slow")


def make_leader_policy(kind: str = "shipped", checkpoint: str | Path | None = None, device=None):
    """A leader by name: ``shipped`` (trained; ``checkpoint`` overrides the file), ``pursuit`` (SPEC §10's
    scripted pursuit) or ``pursuit-slow`` (pursuit that slows while turning; reproduces SPEC §10's figures)."""
    if kind not in LEADER_KINDS:
        raise ValueError(f"unknown leader {kind!r}; known: {LEADER_KINDS}")
    if kind == "shipped":
        return load_leader_policy(checkpoint, device=device)
    from .scripted import PursuitLeader
    return PursuitLeader(turn_slowdown_floor=0.4 if kind == "pursuit-slow" else None)
