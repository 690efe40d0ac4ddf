"""Follower-layer evaluation: formation controllers behind a frozen leader, B parallel episodes (SPEC §8)."""
from __future__ import annotations

import time

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from tqdm.auto import tqdm

from .config import ControlConfig, FormationConfig, FormationEnvConfig
from .envs import make_formation_env
from .formations import formation_offsets
from .rollouts import LONG_EVAL, rollout_first_episodes
from .metrics import episode_metrics, formation_mean_errors, smoothness_samples, smoothness_summary, summarize
from .stats import mean_ci

CONTROLLERS = {
    "ff+pd": dict(use_ff=True, use_pd=True, use_rl=False),
    "pd": dict(use_ff=False, use_pd=True, use_rl=False),
    "ff": dict(use_ff=True, use_pd=False, use_rl=False),
    "hm-drl": dict(use_ff=True, use_pd=True, use_rl=True),
}


def formation_label(formation: dict) -> str:
    """``"triangle"`` or ``"offsets ((X, Y), ...)"`` for a formation config dict."""
    return f"offsets {tuple(map(tuple, formation['offsets']))}" if formation.get("offsets") else formation["name"]


def residual_mismatch(trained_env: dict | None, env_cfg: FormationEnvConfig) -> str | None:
    """Why a residual trained with env config ``trained_env`` (a dict) cannot act in ``env_cfg``, or None.

    One actor per follower with an observation sized by N: a residual fits only formations of its N."""
    if not trained_env:
        return None
    trained = FormationConfig.from_dict(trained_env["formation"])
    n_trained = len(formation_offsets(trained))
    n = len(formation_offsets(env_cfg.formation, env_cfg.follower))
    if n == n_trained:
        return None
    label = formation_label(trained_env["formation"])
    return (f"this residual was trained for {n_trained} followers (formation {label}); formation "
            f"{formation_label(env_cfg.formation.to_dict())} has {n}: train one for it with "
            "recipes/sac_followers_per.py --formation ...")


def trained_accel(trained_env: dict | None) -> float | None:
    """The follower acceleration limit [m/s^2] a residual was trained under (``None``: the paper's instant velocity)."""
    return ((trained_env or {}).get("follower") or {}).get("max_accel", 0.0) or None


def accel_mismatch(trained_env: dict | None, follower_accel: float | None) -> str | None:
    """How ``--follower-accel follower_accel`` differs from the limit a residual (env config ``trained_env``) was
    trained under, as the rest of a sentence about that residual; ``None`` where they agree."""
    trained = trained_accel(trained_env)
    if trained == (follower_accel or None):
        return None
    given = "no --follower-accel" if not follower_accel else f"--follower-accel {follower_accel:g}"
    was = ("without a follower acceleration limit" if trained is None
           else f"for followers limited to {trained:g} m/s^2")
    return f"was trained {was}, and {given} asks for another"


def controller_config(name: str, base: ControlConfig | None = None) -> ControlConfig:
    """The ``ControlConfig`` of a named controller (``ff+pd``, ``pd``, ``ff``, ``hm-drl``)."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; known: {sorted(CONTROLLERS)}")
    return (base or ControlConfig()).replace(**CONTROLLERS[name])


class ZeroResidual(TensorDictModuleBase):
    """The no-learning policy: writes ``("followers", "action") = 0`` of the env's action shape."""

    def __init__(self, shape):
        super().__init__()
        self.shape = tuple(shape)
        self.in_keys, self.out_keys = [], [("followers", "action")]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.out_keys[0], torch.zeros(self.shape, device=tensordict.device))
        return tensordict


class DampingResidual(TensorDictModuleBase):
    """A hand-written residual ``a = clip(k e - c e_dot, -1, 1)`` from the PD's error and derivative estimate
    (``("followers", "error")``, ``("followers", "error_rate")``): it adds ``k a_scaling`` to ``K_p`` and removes
    ``c a_scaling`` from ``K_d``, as far as the residual's authority allows (``k = 0``: pure damping removal).
    A reference point for what a learned residual could reach (docs/followers.md); it reads the controller's
    state, which the learned actor sees only through its observation."""

    def __init__(self, c: float = 1.0, k: float = 0.0):
        super().__init__()
        self.c, self.k = float(c), float(k)
        self.in_keys = [("followers", "error"), ("followers", "error_rate")]
        self.out_keys = [("followers", "action")]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        a = -self.c * tensordict.get(self.in_keys[1])
        if self.k:
            a = a + self.k * tensordict.get(self.in_keys[0])
        tensordict.set(self.out_keys[0], a.clamp(-1.0, 1.0))
        return tensordict


def run_episodes(env: EnvBase, policy: TensorDictModuleBase | None = None, *, seed: int = 0) -> dict:
    """One episode in each of the env's ``B`` worlds, deterministic policies.

    Returns per-episode metrics (``[B]`` tensors, see :func:`hhypidrl.metrics.episode_metrics`),
    plus ``reached``, ``collided``, the followers' acceleration and jerk samples (``accel_samples``,
    ``jerk_samples``: :func:`hhypidrl.metrics.smoothness_samples`) and ``trajectory`` (the first world's leader pose ``[T+1, 3]``,
    follower and desired positions ``[T+1, N, 2]``, target ``[2]``) and the wall time.
    """
    base = env.base_env if hasattr(env, "base_env") else env
    max_steps = base.config.world.max_steps
    policy = policy or ZeroResidual(base.full_action_spec["followers", "action"].shape)
    env.set_seed(seed)
    t0 = time.perf_counter()
    with torch.no_grad():
        first = env.reset()
    ro = rollout_first_episodes(env, policy, max_steps, tensordict=first)
    wall = time.perf_counter() - t0
    nxt = ro.get("next")
    done = nxt.get("done")[..., 0]
    before = (done.long().cumsum(-1) - done.long()) > 0
    valid = ~before
    m_pos, m_sp = formation_mean_errors(nxt.get(("followers", "position_error"))[..., 0],
                                        nxt.get(("followers", "spacing_error"))[..., 0])
    reached = (nxt.get("reached")[..., 0] & valid).any(-1)
    collided = (nxt.get("collision")[..., 0] & valid).any(-1)
    cfg = base.config
    out = episode_metrics(m_pos, m_sp, valid, reached, collided, cfg.success_window, cfg.success_threshold)
    velocity = torch.cat((first.get(("followers", "velocity")).unsqueeze(1), nxt.get(("followers", "velocity"))), 1)
    out["accel_samples"], out["jerk_samples"] = smoothness_samples(velocity, valid, cfg.world.dt)
    out.update(reached=reached, collided=collided, wall_s=wall)
    t_k = int(out["steps"][0])
    out["trajectory"] = {
        "leader_pose": torch.cat((first["leader_pose"][:1], nxt["leader_pose"][0, :t_k])),
        "positions": torch.cat((first["followers", "position"][:1], nxt["followers", "position"][0, :t_k])),
        "desired": torch.cat((first["followers", "desired_position"][:1], nxt["followers", "desired_position"][0, :t_k])),
        "target": first["leader_target"][0],
    }
    return out


EVAL_CHUNK = 200


def evaluate(env_factory, episodes: int, *, policy=None, seed: int = 0, chunk: int = EVAL_CHUNK,
             keep_episodes: bool = False) -> tuple[dict, dict]:
    """Run ``episodes`` episodes in chunks of at most ``chunk`` parallel worlds.

    ``env_factory(num_envs)`` builds an env; chunk ``k`` is seeded ``seed + k``. Returns the
    summary (means with 95 % intervals, see :func:`hhypidrl.metrics.summarize`) and the first
    chunk's trajectory; the summary includes the followers' realised acceleration and jerk (mean, p95, max:
    :data:`hhypidrl.metrics.SMOOTHNESS_KEYS`), pooled over followers, steps and episodes. ``keep_episodes`` adds ``summary["per_episode"]``: each episode's
    ``avg_pos_err``, ``avg_dist_err``, ``success``, ``steps`` and ``reached`` as lists, for paired comparisons of
    controllers on the same seeded episodes.
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise ValueError(f"chunk must be an int >= 1, got {chunk!r}")
    parts, traj, wall = [], None, 0.0
    done_eps, k = 0, 0
    bar = tqdm(total=episodes, unit="episode", desc="evaluating", leave=False, disable=episodes <= LONG_EVAL)
    while done_eps < episodes:
        b = min(chunk, episodes - done_eps)
        res = run_episodes(env_factory(b), policy, seed=seed + k)
        traj = traj or res["trajectory"]
        wall += res["wall_s"]
        parts.append({key: res[key] for key in ("avg_pos_err", "avg_dist_err", "success", "steps", "reached", "collided",
                                                "accel_samples", "jerk_samples")})
        done_eps, k = done_eps + b, k + 1
        bar.update(b)
    bar.close()
    merged = {key: torch.cat([p[key] for p in parts]) for key in parts[0]}
    summary = summarize(merged)
    summary.update(smoothness_summary(merged["accel_samples"], merged["jerk_samples"]))
    summary["rollout_wall_s"] = wall
    if keep_episodes:
        summary["per_episode"] = {k: merged[k].tolist() for k in ("avg_pos_err", "avg_dist_err", "success", "steps",
                                                                  "reached")}
    return summary, traj


def observation_of(policy) -> str:
    """The follower observation ``policy`` acts on (``make_formation_env``'s ``observation``): ``"paper"`` for the
    specialists and for no policy, ``"general"`` for a formation-general residual."""
    return getattr(policy, "observation", "paper")


def evaluate_config(config: FormationEnvConfig, episodes: int, *, leader, policy=None, seed: int = 0,
                    device="cpu") -> dict:
    """:func:`evaluate` on ``config``'s env behind ``leader``, keeping ``per_episode`` for paired comparisons
    (:func:`paired_difference`); the summary only (no trajectory)."""
    obs = observation_of(policy)
    summary, _ = evaluate(lambda b: make_formation_env(config, num_envs=b, device=device, leader_policy=leader,
                                                       observation=obs), episodes, policy=policy, seed=seed,
                          keep_episodes=True)
    return summary


def evaluate_with_ff_pd(config: FormationEnvConfig, episodes: int, *, leader, policy=None, seed: int = 0,
                        device="cpu") -> tuple[dict, dict, dict, dict]:
    """``config``'s controller and FF + PD with the same feed-forward (``controller_config("ff+pd",
    config.control)``) behind ``leader`` on the same ``episodes`` from ``seed``.

    Returns ``(summary, ff_pd_summary, paired, trajectory)``: both summaries keep ``per_episode`` (for further pairs),
    ``paired[key]`` is :func:`paired_difference` (controller − FF + PD) for AvgPosErr and AvgDistErr, ``trajectory``
    the controller's first episode."""
    def factory(cfg):
        return lambda b: make_formation_env(cfg, num_envs=b, device=device, leader_policy=leader,
                                            observation=observation_of(policy))

    summary, traj = evaluate(factory(config), episodes, policy=policy, seed=seed, keep_episodes=True)
    ref_cfg = config.replace(control=controller_config("ff+pd", config.control))
    ref, _ = evaluate(factory(ref_cfg), episodes, seed=seed, keep_episodes=True)
    paired = {k: paired_difference(summary, ref, k) for k in ("avg_pos_err", "avg_dist_err")}
    return summary, ref, paired, traj


def paired_difference(a: dict, b: dict, key: str = "avg_pos_err") -> tuple[float, float]:
    """Mean and 95 % half-width of ``a - b`` over the same episodes (summaries made with
    ``keep_episodes=True`` from the same seed): tighter than comparing the two intervals."""
    x, y = torch.tensor(a["per_episode"][key]), torch.tensor(b["per_episode"][key])
    if x.shape != y.shape:
        raise ValueError(f"paired_difference needs the same episodes, got {x.numel()} and {y.numel()}")
    return mean_ci(x - y)
