"""Leader-layer evaluation: deterministic batched episodes of a leader policy alone (paper Table 3 analogue)."""
from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase

from .config import LeaderConfig, LeaderEnvConfig, WorldConfig
from .envs.factory import make_leader_env
from .geometry import outside_world
from .preflight import LEADER_STEP_BYTES, check_memory, rollout_bytes
from .rollouts import LONG_EVAL, rollout_first_episodes
from .stats import mean_ci, proportion_ci


def first_episode_mask(done: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """For ``done [B, T]`` (bool), the index ``[B]`` of each world's first done step and the mask
    ``[B, T]`` of the steps of that first episode (``t <= first_done``)."""
    T = done.shape[-1]
    idx = torch.arange(T, device=done.device).expand_as(done)
    first = torch.where(done, idx, torch.full_like(idx, T - 1)).amin(-1)
    return first, idx <= first.unsqueeze(-1)


def straight_line_steps(dist0: torch.Tensor, robot: LeaderConfig, world: WorldConfig) -> torch.Tensor:
    """Lower bound on steps to reach the target: cover ``D - r_target`` in a straight line,
    accelerating from rest at ``a_max`` up to ``v_max`` (heading and steering ignored)."""
    s = (dist0 - robot.target_radius).clamp_min(0.0)
    a, v = robot.max_accel, robot.max_speed
    s_acc = v * v / (2 * a)
    t = torch.where(s <= s_acc, torch.sqrt(2 * s / a), v / a + (s - s_acc) / v)
    return t / world.dt


@torch.no_grad()
def leader_rollout(policy, *, episodes: int, seed: int, config: LeaderEnvConfig | None = None,
                   device=None) -> TensorDictBase:
    """``episodes`` deterministic episodes at once from seed ``seed``: a ``[episodes, T]`` rollout that
    ends once every world has finished its first episode."""
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
    steps = (config or LeaderEnvConfig()).world.max_steps
    check_memory({"the rollout (episodes x world.max_steps)": rollout_bytes(episodes, steps, LEADER_STEP_BYTES)},
                 device or "cpu", "this evaluation")
    env = make_leader_env(config, num_envs=episodes, device=device, seed=seed)
    return rollout_first_episodes(env, policy, env.base_env.config.world.max_steps, progress=episodes > LONG_EVAL)


def leader_episode_stats(rollout: TensorDictBase, config: LeaderEnvConfig | None = None) -> dict[str, torch.Tensor]:
    """Per-episode reward, steps, success, start distance, straight-line bound and whether it ended out of the world
    (``left_world``; a failure that is neither is a time-out) of each world's first episode in a ``[B, T]``
    rollout."""
    config = config or LeaderEnvConfig()
    done = rollout["next", "done"].squeeze(-1)
    first, mask = first_episode_mask(done)
    rows = torch.arange(done.shape[0], device=done.device)
    reward = (rollout["next", "reward"].squeeze(-1) * mask).sum(-1)
    success = rollout["next", "reached"].squeeze(-1)[rows, first]
    dist0 = (rollout["target"][:, 0] - rollout["pose"][:, 0, :2]).norm(dim=-1)
    x, y = rollout["next", "pose"][rows, first, :2].unbind(-1)
    world = config.world
    return {"reward": reward, "steps": (first + 1).float(), "success": success, "dist0": dist0,
            "bound_steps": straight_line_steps(dist0, config.robot, world),
            "left_world": outside_world(x, y, world.width, world.height)}


def summarize_leader(stats: dict[str, torch.Tensor]) -> dict[str, float]:
    """Means with 95 % intervals; steps are also given over successful episodes only."""
    n = int(stats["success"].numel())
    k = int(stats["success"].sum())
    rate, lo, hi = proportion_ci(k, n)
    reward, reward_ci = mean_ci(stats["reward"])
    steps, steps_ci = mean_ci(stats["steps"])
    ok = stats["success"]
    steps_ok, steps_ok_ci = mean_ci(stats["steps"][ok]) if k else (math.nan, math.nan)
    bound_ok, _ = mean_ci(stats["bound_steps"][ok]) if k else (math.nan, math.nan)
    return {"episodes": n, "success_rate": rate, "success_rate_ci": [lo, hi], "avg_reward": reward,
            "avg_reward_ci": reward_ci, "avg_steps": steps, "avg_steps_ci": steps_ci,
            "avg_steps_success": steps_ok, "avg_steps_success_ci": steps_ok_ci,
            "avg_straight_line_steps_success": bound_ok}


def evaluate_leader(policy, *, episodes: int = 200, seed: int = 0, config: LeaderEnvConfig | None = None,
                    device=None) -> tuple[dict[str, float], TensorDictBase]:
    """Summary and the rollout of ``episodes`` deterministic leader episodes from seed ``seed``."""
    rollout = leader_rollout(policy, episodes=episodes, seed=seed, config=config, device=device)
    return summarize_leader(leader_episode_stats(rollout, config)), rollout
