"""The leader's policy: building it, saving it small, and loading the one shipped with the package."""
from __future__ import annotations

from pathlib import Path

import torch
from torch import nn
from torchrl.modules import ProbabilisticActor

from ..checkpoints import CheckpointError, load_checkpoint
from ..config import ConfigError, FeasibilityConfig, FormationConfig, LeaderEnvConfig
from ..observations import leader_obs_dim
from .sac import make_actor

LEADER_OBS_DIM, LEADER_ACT_DIM = 8, 2
ASSETS = Path(__file__).resolve().parent.parent / "assets"
SHIPPED_LEADER = ASSETS / "leader.pt"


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
    feasibility = LeaderEnvConfig.from_dict(state["env_config"]).feasibility
    actor = make_actor(leader_obs_dim(feasibility), LEADER_ACT_DIM, state["hidden"], device=device)
    actor.load_state_dict(state["actor"])
    check_observation_width(actor, path if path is not None else SHIPPED_LEADER, feasibility)
    return actor.eval()


def check_observation_width(actor: nn.Module, path, feasibility: FeasibilityConfig) -> None:
    """Make ``actor`` refuse, in one line naming the file and the config it needs, an observation of another width
    (a leader trained with ``feasibility.observe`` in an env without it, or the reverse), instead of a matrix-shape
    error from inside the network. A forward pre-hook on the first layer: the weights and their keys are untouched."""
    first = next(m for m in actor.modules() if isinstance(m, nn.Linear))
    want = first.in_features

    def check(module, args):
        got = args[0].shape[-1]
        if got != want:
            raise ValueError(
                f"the leader policy {path} reads an observation of {want} values (feasibility.enabled = "
                f"{feasibility.enabled}, observe = {feasibility.observe}, follower_max_accel = "
                f"{feasibility.follower_max_accel}), this env gives {got}: build the env with the policy's own config "
                f"(hhypidrl.agents.leader.load_leader_env_config(path)), or pass the recipe's --formation / "
                f"--follower-accel that it was trained for")
    first.register_forward_pre_hook(check)


def warm_start_actor(path: str | Path, obs_dim: int, hidden: int | None = None) -> ProbabilisticActor:
    """The actor of the leader policy file ``path`` (safe-loaded) for a run whose observation has ``obs_dim``
    values and whose hidden layers are ``hidden`` wide (``None``: the file's width).

    The leader's observation only grows by appending features (the feasible steering interval, then the
    acceleration room, ``observations.leader_obs_dim``), so a policy trained on a narrower one keeps its meaning:
    its first layer is widened with zero weights for the new features and acts exactly as before. A wider
    observation or another width is refused in one line naming ``LeaderSACConfig.init_actor``."""
    state = _policy_state(path, hint="give a leader policy file (a best.pt or a shipped one)")
    got = leader_obs_dim(LeaderEnvConfig.from_dict(state["env_config"]).feasibility)
    hidden = state["hidden"] if hidden is None else hidden
    if got > obs_dim or state["hidden"] != hidden:
        raise ConfigError(f"LeaderSACConfig.init_actor = {str(path)!r} reads {got} observation values with width "
                          f"{state['hidden']}; this run needs at most {obs_dim} values (its observation) and width "
                          f"{hidden}")
    source = make_actor(got, LEADER_ACT_DIM, hidden)
    source.load_state_dict(state["actor"])
    first = next(m for m in source.modules() if isinstance(m, nn.Linear))
    target = make_actor(obs_dim, LEADER_ACT_DIM, hidden)
    with torch.no_grad():
        for mine, theirs in zip(target.parameters(), source.parameters()):
            if theirs is first.weight:
                mine.zero_()
                mine[:, :got] = theirs
            else:
                mine.copy_(theirs)
    return target.eval()


def load_leader_env_config(path: str | Path | None = None) -> LeaderEnvConfig:
    """The env config a leader checkpoint was trained with (its ``feasibility`` included)."""
    return LeaderEnvConfig.from_dict(_policy_state(path)["env_config"])


LEADER_KINDS = ("shipped", "formation-aware", "pursuit", "pursuit-slow")


def accel_tag(follower_accel: float | None) -> str:
    """``"_a3"`` for a follower acceleration limit of 3 m/s^2, ``""`` without one: the suffix of shipped files."""
    return "" if not follower_accel else f"_a{follower_accel:g}"


def formation_aware_leader_path(formation: str, follower_accel: float | None = None) -> Path:
    """The leader shipped for ``formation``, trained with that formation's feasibility limit in the loop
    (``hhypidrl/assets/leader_<formation>.pt``; with the followers' acceleration limit ``follower_accel`` too:
    ``leader_<formation>_a<A>.pt``); a :class:`CheckpointError` naming the ones that are shipped."""
    path = ASSETS / f"leader_{formation}{accel_tag(follower_accel)}.pt"
    if not path.exists():
        have = sorted(p.stem[len("leader_"):] for p in ASSETS.glob("leader_*.pt"))
        what = f"formation {formation!r}" + (f" and a follower acceleration of {follower_accel:g} m/s^2"
                                             if follower_accel else "")
        flags = f"--formation {formation}" + (f" --follower-accel {follower_accel:g}" if follower_accel else "")
        raise CheckpointError(f"no formation-aware leader is shipped for {what} (shipped for: "
                              f"{', '.join(have) or 'none'}); train one with recipes/sac_leader.py {flags} "
                              "--observe-limit and pass its best.pt as the leader checkpoint")
    return path


def formation_label(formation: FormationConfig) -> str:
    """A formation's name for files and tables: its ``name``, or ``custom`` when explicit ``offsets`` override it."""
    return "custom" if formation.offsets else formation.name


def formation_aware_leader_for(formation: FormationConfig, follower_accel: float | None = None
                               ) -> tuple[Path, FeasibilityConfig, str | None]:
    """The formation-aware leader to drive ``formation``: ``(policy file, the limit the env must apply, note)``.

    A named formation with a shipped leader gets it, with the limit it was trained under (``note`` is ``None``). Any
    other formation (explicit offsets, or a name with no leader shipped) gets the triangle's leader under this
    formation's *own* limit: the leader observes its feasible steering interval, so it drives the slots it is given;
    ``note`` says so in one line."""
    if not formation.offsets and (ASSETS / f"leader_{formation.name}{accel_tag(follower_accel)}.pt").exists():
        path = formation_aware_leader_path(formation.name, follower_accel)
        return path, load_leader_env_config(path).feasibility, None
    path = formation_aware_leader_path("triangle", follower_accel)
    trained = load_leader_env_config(path).feasibility
    what = "this formation" if formation.offsets else f"formation {formation.name!r}"
    note = (f"no formation-aware leader is shipped for {what}: driving with the triangle's ({path.name}) under "
            f"{what}'s own limit (kappa {trained.kappa:g}, v_f,max {trained.follower_max_speed:g} m/s)")
    return path, trained.replace(formation=formation), note


def leader_checkpoint_path(kind: str, checkpoint: str | Path | None = None, formation: str | None = None,
                           follower_accel: float | None = None) -> Path | None:
    """The policy file behind a trained leader kind (``checkpoint`` overrides it); ``None`` for scripted kinds."""
    if kind not in LEADER_KINDS:
        raise ValueError(f"unknown leader {kind!r}; known: {LEADER_KINDS}")
    if checkpoint is not None and kind in ("shipped", "formation-aware"):
        return Path(checkpoint)
    if kind == "shipped":
        return SHIPPED_LEADER
    if kind == "formation-aware":
        if formation is None:
            raise ValueError("leader 'formation-aware' needs the formation it was trained for")
        return formation_aware_leader_path(formation, follower_accel)
    return None


def leader_feasibility(kind: str, checkpoint: str | Path | None = None, formation: str | None = None,
                       follower_accel: float | None = None) -> FeasibilityConfig:
    """The feasibility limit a leader kind was trained with (off for the paper leader and the scripted ones):
    the env that runs the leader must apply it, or the policy drives a motion it never learned."""
    path = leader_checkpoint_path(kind, checkpoint, formation, follower_accel)
    return FeasibilityConfig() if path is None else load_leader_env_config(path).feasibility


def replan_for_accel(trained: FeasibilityConfig, follower_accel: float | None, source: str | Path | None
                     ) -> FeasibilityConfig:
    """The limit a leader trained under ``trained`` drives under for followers limited to ``follower_accel``
    (``None``: its own): its acceleration limit moved to ``follower_accel``, so it plans for what those followers can
    do. A :class:`ConfigError` naming ``source`` for a leader trained without an acceleration limit: its
    observation lacks the limit's features."""
    if follower_accel is None or follower_accel == trained.follower_max_accel:
        return trained
    if not trained.accel_enabled:
        raise ConfigError(f"--follower-accel {follower_accel:g}: {source} was trained without a follower "
                          "acceleration limit, so it does not observe one; run it under a limit with "
                          "benchmarks/leader_under_accel.py")
    return trained.replace(follower_max_accel=follower_accel)


def leader_and_limit(kind: str, checkpoint: str | Path | None = None, formation: str | None = None,
                     follower_accel: float | None = None, device=None
                     ) -> tuple[nn.Module, FeasibilityConfig, str | None]:
    """A leader by name and the limit its env must apply: ``(policy, limit, note)``.

    Without ``checkpoint``: the file shipped for ``kind`` (for ``formation`` and ``follower_accel``, see
    :func:`formation_aware_leader_path`) under the limit it was trained with. With ``checkpoint``: that file, and a
    leader trained under another follower acceleration limit plans for ``follower_accel``'s
    (:func:`replan_for_accel`); ``note`` then says so in one line (else ``None``). A leader trained without one
    keeps its own limit: it cannot observe another, and followers limited behind it are a hierarchy of their own."""
    policy = make_leader_policy(kind, checkpoint, device, formation, follower_accel)
    trained = leader_feasibility(kind, checkpoint, formation, follower_accel)
    if checkpoint is None or not trained.accel_enabled:
        return policy, trained, None
    limit = replan_for_accel(trained, follower_accel, checkpoint)
    note = None if limit == trained else (f"the leader plans for a_f = {follower_accel:g} m/s^2 (trained under "
                                          f"{trained.follower_max_accel:g} m/s^2)")
    return policy, limit, note


def accel_leader_env(formation: str, follower_accel: float, checkpoint: str | Path | None = None, device=None
                     ) -> tuple[nn.Module, LeaderEnvConfig, Path]:
    """The learned leader that drives ``formation`` under the followers' acceleration limit ``follower_accel`` (the
    one shipped for both, or ``checkpoint``'s planning for it, :func:`leader_and_limit`) with the leader env config it
    drives in and its file: ``(policy, config, path)``. A :class:`CheckpointError` where the file was trained without
    an acceleration limit (it cannot plan for one) or for another formation."""
    slots = FormationConfig(name=formation).slots()
    path = leader_checkpoint_path("formation-aware", checkpoint, formation, follower_accel)
    trained = load_leader_env_config(path)
    if not trained.feasibility.accel_enabled:
        raise CheckpointError(f"{path}: trained without a follower acceleration limit, it cannot plan for one")
    policy, limit, _ = leader_and_limit("formation-aware", checkpoint, formation, follower_accel, device)
    if limit.formation.slots() != slots:
        raise CheckpointError(f"{path}: trained for formation {limit.formation.name}, not {formation}")
    return policy, LeaderEnvConfig(world=trained.world, robot=trained.robot, feasibility=limit), path


def make_leader_policy(kind: str = "shipped", checkpoint: str | Path | None = None, device=None,
                       formation: str | None = None, follower_accel: float | None = None):
    """A leader by name: ``shipped`` (the paper leader; ``checkpoint`` overrides the file), ``formation-aware``
    (the leader shipped for ``formation`` and, if given, the followers' acceleration limit ``follower_accel``, see
    :func:`formation_aware_leader_path`; ``checkpoint`` overrides it), ``pursuit`` (SPEC §10's scripted pursuit)
    or ``pursuit-slow`` (pursuit that slows while turning; reproduces SPEC §10's figures)."""
    path = leader_checkpoint_path(kind, checkpoint, formation, follower_accel)
    if path is not None:
        return load_leader_policy(path, device=device)
    from .scripted import PursuitLeader
    return PursuitLeader(turn_slowdown_floor=0.4 if kind == "pursuit-slow" else None)
