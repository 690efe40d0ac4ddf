"""SAC training of the leader (paper §IV-A, Table 1) on the shared off-policy loop.

The kept policy (``best.pt``) is the one with the highest deterministic evaluation success rate (capped at
``keep_success_cap``), ties broken by fewer steps, on ``eval_episodes`` episodes from ``eval_seed`` (not the
test seed). A cap below 1 keeps the fastest policy among those that meet it: under a reward that pays for a
slow approach, the first policy to reach full success is rarely the one worth keeping.
"""
from __future__ import annotations

import torch
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import RewardSum

from ..agents.escape import edge_escape_action
from ..agents.leader import LEADER_ACT_DIM, leader_policy_state, warm_start_actor
from ..agents.sac import BehaviourCloning, SACAgent, make_sac_agent
from ..config import ConfigError, EdgeEscapeConfig, LeaderEnvConfig, LeaderSACConfig
from ..envs.factory import make_leader_env
from ..envs.leader import REWARD_TERMS
from ..leader_eval import leader_episode_stats, leader_rollout, summarize_leader
from ..observations import leader_obs_dim
from ..preflight import FLOAT, LEADER_STEP_BYTES, rollout_bytes, sac_floats, transition_bytes
from .base import OffPolicyTrainer

REPLAY_KEYS = ("observation", "action", ("next", "observation"), ("next", "reward"), ("next", "done"),
               ("next", "terminated"))
TRAJ_WORLDS = 4


def build_agent(cfg: LeaderSACConfig, device, obs_dim: int = leader_obs_dim()) -> SACAgent:
    return make_sac_agent(obs_dim, LEADER_ACT_DIM, hidden=cfg.hidden, gamma=cfg.gamma, tau=cfg.tau,
                          actor_lr=cfg.actor_lr, critic_lr=cfg.critic_lr, alpha=cfg.alpha,
                          learn_alpha=cfg.learn_alpha, alpha_lr=cfg.alpha_lr,
                          target_entropy=-float(LEADER_ACT_DIM), device=device)


def collection_config(env_cfg: LeaderEnvConfig, train_cfg: LeaderSACConfig) -> LeaderEnvConfig:
    """The env config the collector's worlds use: ``env_cfg`` with ``train_cfg.train_spawn_margin`` and
    ``train_cfg.train_edge_start_share`` (where set) in place of the robot's own spawn rule."""
    for name, value in (("spawn_margin", train_cfg.train_spawn_margin),
                        ("edge_start_share", train_cfg.train_edge_start_share)):
        if value > 0:
            try:
                env_cfg = env_cfg.replace(robot=env_cfg.robot.replace(**{name: value}))
            except ConfigError as e:
                raise ConfigError(f"LeaderSACConfig.train_{name} = {value:g}: {e}") from None
    return env_cfg


def first_episode_paths(rollout, n: int) -> list[dict]:
    """Pose sequences ``[T_i, 3]``, targets and outcome of the first episode of the first ``n`` worlds."""
    stats = leader_episode_stats(rollout)
    paths = []
    for i in range(min(n, rollout.shape[0])):
        t = int(stats["steps"][i])
        pose = torch.cat((rollout["pose"][i, :1], rollout["next", "pose"][i, :t]), 0)
        paths.append({"pose": pose.cpu(), "target": rollout["target"][i, 0].cpu().clone(), "success": bool(stats["success"][i])})
    return paths


class LeaderTrainer(OffPolicyTrainer):
    """One SAC learner on ``num_envs`` batched leader worlds with a uniform replay buffer."""

    train_cfg_cls, env_cfg_cls, desc = LeaderSACConfig, LeaderEnvConfig, "leader SAC"

    def __init__(self, run_dir, train_cfg=None, env_cfg=None, *, resume: bool = False, **kwargs):
        if train_cfg is not None:
            collection_config(env_cfg or LeaderEnvConfig(), train_cfg)      # refused before the run folder exists
            if train_cfg.bc_escape and not (env_cfg or LeaderEnvConfig()).feasibility.observe:
                raise ConfigError("LeaderSACConfig.bc_escape clones the edge escape, which reads the steering angle: "
                                  "the leader must observe its limit (--observe-limit)")
        self._warm = None if resume or train_cfg is None or not train_cfg.init_actor else warm_start_actor(
            train_cfg.init_actor, leader_obs_dim((env_cfg or LeaderEnvConfig()).feasibility), train_cfg.hidden)
        super().__init__(run_dir, train_cfg, env_cfg, resume=resume, **kwargs)

    def memory_needs(self) -> dict[str, int]:
        c, obs = self.cfg, leader_obs_dim(self.env_cfg.feasibility)
        return {"replay buffer (buffer_size)": c.buffer_size * transition_bytes(obs, 2),
                "networks (hidden)": sac_floats(obs, 2, c.hidden) * FLOAT,
                "evaluation rollouts (eval_episodes x world.max_steps)":
                    rollout_bytes(c.eval_episodes, self.env_cfg.world.max_steps, LEADER_STEP_BYTES),
                "collector batch (frames_per_batch)": rollout_bytes(c.frames_per_batch, 1, LEADER_STEP_BYTES)}

    def build_learner(self) -> None:
        self.agent = build_agent(self.cfg, self.device, leader_obs_dim(self.env_cfg.feasibility))
        self.buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(self.cfg.buffer_size, device=self.device),
                                             batch_size=self.cfg.batch_size)
        if self._warm is not None:
            self.agent.actor.load_state_dict(self._warm.state_dict())
        if self.cfg.bc_weight > 0:                          # the start it clones (reloaded from its file on resume)
            reference = self._warm if self._warm is not None else warm_start_actor(
                self.cfg.init_actor, leader_obs_dim(self.env_cfg.feasibility), self.cfg.hidden)
            override = None
            if self.cfg.bc_escape:
                world, robot = self.env_cfg.world, self.env_cfg.robot
                override = lambda obs: edge_escape_action(obs, world, robot, EdgeEscapeConfig())  # noqa: E731
            self.agent.bc = BehaviourCloning(self.agent.actor, reference.to(self.device), self.cfg.bc_weight, override)

    def make_env(self, seed: int):
        env = make_leader_env(collection_config(self.env_cfg, self.cfg), num_envs=self.cfg.num_envs,
                              device=self.device, seed=seed)
        env.append_transform(RewardSum())
        return env

    @property
    def policy(self):
        return self.agent.actor

    def store(self, batch) -> None:
        self.buffer.extend(batch.select(*REPLAY_KEYS).reshape(-1))

    def reward_terms(self, batch) -> dict:
        return {k: batch.get(("next", "reward_terms", k)).mean() for k in REWARD_TERMS}

    def update_step(self) -> dict:
        return self.agent.update(self.buffer.sample(), critic_only=self.updates < self.cfg.critic_warmup_updates)

    def finished_episodes(self, batch) -> list[dict[str, float]]:
        done = batch["next", "done"].squeeze(-1)
        if not done.any():
            return []
        ends = batch["next"][done]
        return [{"reward": r, "steps": s, "success": float(ok)} for r, s, ok in zip(
            ends["episode_reward"].squeeze(-1).tolist(), ends["step_count"].squeeze(-1).tolist(),
            ends["reached"].squeeze(-1).tolist())]

    def evaluate_policy(self):
        rollout = leader_rollout(self.agent.actor, episodes=self.cfg.eval_episodes, seed=self.cfg.eval_seed,
                                 config=self.env_cfg, device=self.device)
        summary = summarize_leader(leader_episode_stats(rollout, self.env_cfg))
        score = (min(summary["success_rate"], self.cfg.keep_success_cap), -summary["avg_steps"])
        return summary, score, {"paths": first_episode_paths(rollout, TRAJ_WORLDS)}

    def best_state(self, summary: dict) -> dict:
        meta = {"frames": self.frames, "updates": self.updates, "wall_s": self.wall, "seed": self.seed,
                "eval": {k: summary[k] for k in ("success_rate", "avg_steps", "avg_reward", "episodes")},
                "eval_seed": self.cfg.eval_seed}
        return leader_policy_state(self.agent.actor, hidden=self.cfg.hidden, env_config=self.env_cfg, meta=meta)

    def learner_state(self) -> dict:
        return self.agent.state_dict()

    def load_learner_state(self, state: dict) -> None:
        self.agent.load_state_dict(state)

    def replay_buffers(self) -> dict:
        return {"leader": self.buffer}

    def target_met(self, summary: dict) -> bool:
        return summary["success_rate"] >= self.cfg.stop_success

    def postfix(self, summary: dict) -> dict:
        return {"success": f"{summary['success_rate']:.3f}", "steps": f"{summary['avg_steps']:.1f}",
                "best": f"{self.best_score[0]:.3f}", "upd": self.updates}
