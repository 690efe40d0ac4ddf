"""Training of the HM-DRL residual: one SAC + PER learner per follower (paper Algorithm 1, Table 5),
stepped in one batched update (``learner = "team"``) or one after the other (``"list"``).

The leader is the frozen shipped policy, *sampled* during training (Algorithm 1: "sample the
leader's action") and deterministic at evaluation (both configurable through
``FormationEnvConfig.leader_deterministic``). Every evaluation also reports the no-learning
FF + PD baseline on the same episodes, and ``best.pt`` keeps the residual with the highest success
rate, then the lowest AvgPosErr: a residual that does not beat FF + PD is visible at once.
"""
from __future__ import annotations

from pathlib import Path

import torch

from ..agents.followers import FollowerTeam, follower_policy_state
from ..agents.leader import load_leader_policy
from ..agents.per import BetaSchedule
from ..agents.team import BatchedFollowerTeam
from ..checkpoints import load_checkpoint
from ..config import ConfigError, FormationEnvConfig
from ..config.follower_sac import FollowerSACConfig
from ..envs.factory import make_formation_env
from ..envs.formation import FOLLOWER_REWARD_TERMS
from ..follower_eval import EVAL_CHUNK, controller_config, evaluate
from ..formations import formation_offsets
from ..metrics import episode_metrics
from ..observations import follower_obs_dim
from ..preflight import FLOAT, formation_step_bytes, rollout_bytes, sac_floats, transition_bytes
from .base import OffPolicyTrainer

GROUP = "followers"


class EpisodeTracker:
    """Per-world running records of the episodes in flight, so finished training episodes can be
    scored with the exact SPEC §8 rule (tail-window errors), vectorised over worlds."""

    def __init__(self, num_envs: int, n_followers: int, max_steps: int, device):
        self.pos = torch.zeros(num_envs, max_steps, device=device)
        self.spacing = torch.zeros(num_envs, max_steps, device=device)
        self.reward = torch.zeros(num_envs, n_followers, device=device)
        self.t = torch.zeros(num_envs, dtype=torch.long, device=device)
        self.rows = torch.arange(num_envs, device=device)

    def add(self, nxt) -> list[dict[str, float]]:
        """Record one step ``nxt`` (the ``"next"`` tensordict, batch ``[B]``); return finished episodes."""
        self.pos[self.rows, self.t] = nxt.get((GROUP, "position_error"))[..., 0].mean(-1)
        self.spacing[self.rows, self.t] = nxt.get((GROUP, "spacing_error"))[..., 0].mean(-1)
        self.reward += nxt.get((GROUP, "reward"))[..., 0]
        self.t += 1
        done = nxt.get("done")[..., 0]
        if not done.any():
            return []
        idx = done.nonzero().view(-1)
        steps = self.t[idx]
        valid = torch.arange(self.pos.shape[1], device=self.pos.device) < steps.unsqueeze(-1)
        m = episode_metrics(self.pos[idx], self.spacing[idx], valid, nxt.get("reached")[idx, 0],
                            nxt.get("collision")[idx, 0])
        out = []
        for k, row in enumerate(idx.tolist()):
            ep = {"avg_pos_err": float(m["avg_pos_err"][k]), "avg_dist_err": float(m["avg_dist_err"][k]),
                  "success": float(m["success"][k]), "steps": float(steps[k]),
                  "collided": float(nxt.get("collision")[row, 0])}
            ep.update({f"reward_f{i}": float(r) for i, r in enumerate(self.reward[row].tolist())})
            out.append(ep)
        self.t[idx] = 0
        self.reward[idx] = 0.0
        return out


def warm_start_actors(cfg: FollowerSACConfig, env_cfg: FormationEnvConfig) -> list[dict]:
    """The actor weights of ``cfg.init_actors`` (a follower policy file, safe-loaded), checked against the
    followers, observation and width of this run before anything is written; one line naming the field if not."""
    path = cfg.init_actors
    state = load_checkpoint(path, "followers", hint="give a follower policy file (a best.pt or a shipped one)")
    n = int(formation_offsets(env_cfg.formation, env_cfg.follower).shape[0])
    want = (n, follower_obs_dim(n), cfg.hidden)
    got = (len(state["actors"]), state["obs_dim"], state["hidden"])
    if got != want:
        raise ConfigError(f"FollowerSACConfig.init_actors = {path!r} holds {got[0]} actors of {got[1]} inputs and "
                          f"width {got[2]}; this run needs {want[0]} of {want[1]} and width {want[2]}")
    return state["actors"]


class FollowerTrainer(OffPolicyTrainer):
    """``N`` independent SAC + PER learners on ``num_envs`` batched formation worlds (``cfg.learner``: batched or a
    list; both save the same checkpoints, so a run folder of either resumes into the other)."""

    train_cfg_cls, env_cfg_cls, desc = FollowerSACConfig, FormationEnvConfig, "followers SAC+PER"
    best_kind = "followers"

    def __init__(self, run_dir, train_cfg=None, env_cfg=None, *, leader_policy=None, resume: bool = False,
                 **kwargs):
        self._leader = leader_policy
        self._warm = None if resume or train_cfg is None or not train_cfg.init_actors else \
            warm_start_actors(train_cfg, env_cfg if env_cfg is not None else FormationEnvConfig())
        super().__init__(run_dir, train_cfg, env_cfg, resume=resume, **kwargs)

    def memory_needs(self) -> dict[str, int]:
        c = self.cfg
        n = int(formation_offsets(self.env_cfg.formation, self.env_cfg.follower).shape[0])
        obs, step = follower_obs_dim(n), formation_step_bytes(n)
        return {"replay buffers (buffer_size, one per follower)": n * c.buffer_size * transition_bytes(obs, 2),
                "networks (hidden, one set per follower)": n * sac_floats(obs, 2, c.hidden) * FLOAT,
                "evaluation rollouts (eval_episodes x world.max_steps)":
                    rollout_bytes(min(c.eval_episodes, EVAL_CHUNK), self.env_cfg.world.max_steps, step),
                "collector batch (frames_per_batch)": rollout_bytes(c.frames_per_batch, 1, step)}

    def build_learner(self) -> None:
        c = self.cfg
        self.leader = self._leader if self._leader is not None else load_leader_policy(device=self.device)
        self.n_followers = int(formation_offsets(self.env_cfg.formation, self.env_cfg.follower).shape[0])
        self.obs_dim = follower_obs_dim(self.n_followers)
        learner = {"team": BatchedFollowerTeam, "list": FollowerTeam}[c.learner]
        self.team = learner(self.n_followers, self.obs_dim, hidden=c.hidden, gamma=c.gamma, tau=c.tau,
                             actor_lr=c.actor_lr, critic_lr=c.critic_lr, alpha_lr=c.alpha_lr,
                             alpha_init=c.alpha_init, target_entropy=c.target_entropy, batch_size=c.batch_size,
                             buffer_size=c.buffer_size, per_alpha=c.per_alpha, per_eps=c.per_eps,
                             beta=BetaSchedule(c.per_beta_start, c.per_beta_end, c.per_beta_updates),
                             actor_init_scale=c.actor_init_scale, critic=c.critic,
                             hold=self.env_cfg.control.residual_hold,
                             terminal_key="collision" if c.bootstrap_leader_end else None, device=self.device)
        self.tracker = EpisodeTracker(c.num_envs, self.n_followers, self.env_cfg.world.max_steps, self.device)
        self.baseline: dict | None = None
        if self._warm is not None:
            self.team.load_actor_states(self._warm)

    def make_env(self, seed: int):
        self.tracker.t.zero_()
        self.tracker.reward.zero_()
        return make_formation_env(self.env_cfg, num_envs=self.cfg.num_envs, device=self.device, seed=seed,
                                  leader_policy=self.leader)

    @property
    def policy(self):
        return self.team.policy

    def store(self, batch) -> None:
        self.team.extend(batch)

    def can_update(self) -> bool:
        return all(len(rb) > 0 for rb in self.team.buffers)      # with a long hold the first batch may add none

    def update_step(self) -> dict:
        c = self.cfg
        if self.updates == 0 and c.critic_init_from_data and c.bootstrap_leader_end:
            self.team.init_critics_from_data(c.gamma)
        per_agent = self.team.update(self.updates, critic_only=self.updates < c.critic_warmup_updates)
        return {f"f{i}/{k}": v for i, losses in enumerate(per_agent) for k, v in losses.items()}

    def reward_terms(self, batch) -> dict:
        return {k: batch.get(("next", GROUP, "reward_terms", k)).mean() for k in FOLLOWER_REWARD_TERMS}

    def finished_episodes(self, batch) -> list[dict[str, float]]:
        nxt = batch.get("next")
        out = []
        for t in range(batch.shape[1]):
            out += self.tracker.add(nxt[:, t])
        return out

    def _evaluate(self, control, policy):
        cfg = self.env_cfg.replace(control=control, leader_deterministic=True)
        summary, traj = evaluate(lambda b: make_formation_env(cfg, num_envs=b, device=self.device,
                                                              leader_policy=self.leader),
                                 self.cfg.eval_episodes, policy=policy, seed=self.cfg.eval_seed)
        return summary, traj

    def evaluate_policy(self):
        if self.baseline is None:
            self.baseline, _ = self._evaluate(controller_config("ff+pd", self.env_cfg.control), None)
        summary, traj = self._evaluate(self.env_cfg.control, self.team.policy)
        summary = {**summary, "ff_pd_avg_pos_err": self.baseline["avg_pos_err"],
                   "ff_pd_avg_dist_err": self.baseline["avg_dist_err"],
                   "ff_pd_success_rate": self.baseline["success_rate"]}
        score = (summary["success_rate"], -summary["avg_pos_err"])
        return summary, score, {"trajectory": {k: v.cpu().clone() for k, v in traj.items()}}

    def best_state(self, summary: dict) -> dict:
        meta = {"frames": self.frames, "updates": self.updates, "wall_s": self.wall, "seed": self.seed,
                "eval_seed": self.cfg.eval_seed,
                "eval": {k: summary[k] for k in ("avg_pos_err", "avg_dist_err", "success_rate", "episodes",
                                                  "ff_pd_avg_pos_err")}}
        return follower_policy_state(self.team, hidden=self.cfg.hidden, env_config=self.env_cfg, meta=meta)

    def learner_state(self) -> dict:
        return self.team.state_dict()

    def load_learner_state(self, state: dict) -> None:
        self.team.load_state_dict(state)

    def replay_buffers(self) -> dict:
        return {f"f{i}": rb for i, rb in enumerate(self.team.buffers)}

    def in_flight_state(self) -> dict:
        t = self.tracker
        return {"pos": t.pos.cpu().clone(), "spacing": t.spacing.cpu().clone(), "reward": t.reward.cpu().clone(),
                "t": t.t.cpu().clone()}

    def load_in_flight_state(self, state: dict) -> None:
        for name in ("pos", "spacing", "reward", "t"):
            getattr(self.tracker, name).copy_(state[name])

    def postfix(self, summary: dict) -> dict:
        return {"pos_err": f"{summary['avg_pos_err']:.3f}", "ff+pd": f"{summary['ff_pd_avg_pos_err']:.3f}",
                "success": f"{summary['success_rate']:.2f}", "upd": self.updates}
