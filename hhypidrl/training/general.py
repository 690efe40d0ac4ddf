"""Training of the formation-general residual (issue 21): one shared SAC + PER learner over random formations of
every ``N`` (:mod:`hhypidrl.agents.general`), collected with a TorchRL ``Collector`` from
:class:`~hhypidrl.envs.follower_rows.FollowerRows`.

One formation env per ``N`` in ``[n_min, n_max]`` and per disturbance preset, each world drawing its formation from
a pool of training formations of its ``N`` at every reset, all driven by the triangle's formation-aware leader under
each world's own limit (it observes its feasible steering interval: docs/formations_any.md; with
``follower.max_accel`` set, the triangle's leader shipped for that acceleration limit, docs/acceleration.md).
Validation runs on the triangle, the line and ``validation_random`` random formations of the ``train`` split far
above the pool (never a training or held-out formation), on episodes from ``eval_seed``, each behind its own
formation-aware leader; ``best.pt`` keeps the residual with the highest least success rate, then the lowest mean
paired difference against FF + PD over those formations.
"""
from __future__ import annotations

import torch

from ..agents.general import SharedResidual, shared_policy_state
from ..agents.leader import formation_aware_leader_for, make_leader_policy
from ..agents.per import BetaSchedule
from ..config import ConfigError, FormationConfig, FormationEnvConfig, RandomFormationConfig, scaled_disturbance
from ..config.follower_sac import GeneralFollowerSACConfig
from ..envs.factory import make_formation_env
from ..envs.follower_rows import FollowerRows
from ..follower_eval import EVAL_CHUNK, controller_config, evaluate_config
from ..formation_sampler import SPLIT_SIZE, formation_pool, random_formation
from ..observations import GENERAL_FOLLOWER_OBS_NAMES
from ..preflight import FLOAT, formation_step_bytes, rollout_bytes, sac_floats, transition_bytes
from .base import OffPolicyTrainer
from .followers import EpisodeTracker

#: the first ``train``-split index of the validation formations: far above any pool
VALIDATION_START = SPLIT_SIZE // 2


def validation_formations(count: int) -> list[tuple[str, FormationConfig]]:
    """``(label, formation)`` of the validation set: triangle, line and ``count`` random ones (N 2 … 6)."""
    named = [(n, FormationConfig(name=n)) for n in ("triangle", "line")]
    return named + [(f"validation {k}", random_formation(VALIDATION_START + k, "train", RandomFormationConfig()))
                    for k in range(count)]


class GeneralFollowerTrainer(OffPolicyTrainer):
    """The shared residual on :class:`FollowerRows` of random formations (module docstring)."""

    train_cfg_cls, env_cfg_cls, desc = GeneralFollowerSACConfig, FormationEnvConfig, "general followers SAC+PER"
    best_kind = "followers"

    def __init__(self, run_dir, train_cfg=None, env_cfg=None, **kwargs):
        hold = (env_cfg or FormationEnvConfig()).control.residual_hold
        if hold != 1 and not kwargs.get("resume"):
            raise ConfigError(f"ControlConfig.residual_hold = {hold}: the formation-general residual learns one decision "
                              "a step (residual_hold = 1)")
        super().__init__(run_dir, train_cfg, env_cfg, **kwargs)

    def memory_needs(self) -> dict[str, int]:
        c, obs = self.cfg, len(GENERAL_FOLLOWER_OBS_NAMES)
        worlds = c.num_envs * (c.n_max - c.n_min + 1) * len(c.disturbances)
        return {"replay buffer (buffer_size)": c.buffer_size * transition_bytes(obs, 2),
                "networks (hidden)": sac_floats(obs, 2, c.hidden) * FLOAT,
                "evaluation rollouts (eval_episodes x world.max_steps)":
                    rollout_bytes(min(c.eval_episodes, EVAL_CHUNK), self.env_cfg.world.max_steps,
                                  formation_step_bytes(c.n_max)),
                "collector batch (frames_per_batch)":
                    rollout_bytes(worlds, c.frames_per_batch // c.rows, formation_step_bytes(c.n_max))}

    def build_learner(self) -> None:
        c = self.cfg
        accel = self.env_cfg.follower.max_accel or None
        path, _, _ = formation_aware_leader_for(FormationConfig(name="triangle"), accel)
        self.leader = make_leader_policy("formation-aware", path, self.device)
        self.learner = SharedResidual(len(GENERAL_FOLLOWER_OBS_NAMES), hidden=c.hidden, gamma=c.gamma, tau=c.tau,
                                      actor_lr=c.actor_lr, critic_lr=c.critic_lr, alpha_lr=c.alpha_lr,
                                      alpha_init=c.alpha_init, target_entropy=c.target_entropy,
                                      batch_size=c.batch_size, buffer_size=c.buffer_size, per_alpha=c.per_alpha,
                                      beta=BetaSchedule(c.per_beta_start, c.per_beta_end, c.per_beta_updates),
                                      per_eps=c.per_eps, actor_init_scale=c.actor_init_scale, critic=c.critic,
                                      terminal_key="collision" if c.bootstrap_leader_end else None,
                                      device=self.device)
        self.sub_envs = [(n, d) for d in c.disturbances for n in range(c.n_min, c.n_max + 1)]
        self.pools = {n: formation_pool(n, c.pool_size, follower=self.env_cfg.follower)
                      for n in range(c.n_min, c.n_max + 1)}
        steps = self.env_cfg.world.max_steps
        self.trackers = [EpisodeTracker(c.num_envs, n, steps, self.device) for n, _ in self.sub_envs]
        self._finished: list[dict] = []
        self.validation = []
        for label, formation in validation_formations(c.validation_random):
            path, feasibility, _ = formation_aware_leader_for(formation, accel)
            leader = make_leader_policy("formation-aware", path, self.device)
            self.validation.append((label, formation, feasibility, leader))
        self.baseline: dict | None = None
        self.rows: FollowerRows | None = None

    def _record(self, k: int, nxt) -> None:
        """``FollowerRows.on_step``: score the episodes that ended in sub-env ``k`` (its ``N`` kept with them)."""
        n = self.sub_envs[k][0]
        for ep in self.trackers[k].add(nxt):
            reward = sum(v for key, v in ep.items() if key.startswith("reward_f")) / n
            self._finished.append({**{key: v for key, v in ep.items() if not key.startswith("reward_f")},
                                   "reward": reward, "n": float(n)})

    def make_env(self, seed: int):
        for t in self.trackers:
            t.t.zero_()
            t.reward.zero_()
        self._finished = []
        envs = [make_formation_env(self.env_cfg.replace(disturbance=scaled_disturbance(d)), num_envs=self.cfg.num_envs,
                                   device=self.device, seed=seed + 7919 * k, leader_policy=self.leader,
                                   observation="general", formation_pool=self.pools[n])
                for k, (n, d) in enumerate(self.sub_envs)]
        self.rows = FollowerRows(envs, on_step=self._record, device=self.device)
        return self.rows

    @property
    def policy(self):
        return self.learner.actor

    def store(self, batch) -> None:
        self.learner.extend(batch)

    def can_update(self) -> bool:
        return len(self.learner.buffer) > 0

    def update_step(self) -> dict:
        c = self.cfg
        if self.updates == 0 and c.critic_init_from_data and c.bootstrap_leader_end:
            self.learner.init_critics_from_data()
        return self.learner.update(self.updates, critic_only=self.updates < c.critic_warmup_updates)

    def reward_terms(self, batch) -> dict:
        return {"reward": batch.get(("next", "reward")).mean()}

    def finished_episodes(self, batch) -> list[dict[str, float]]:
        out, self._finished = self._finished, []
        return out

    def _run_validation(self, control, policy) -> dict[str, dict]:
        """Each validation formation behind its formation-aware leader, under the last disturbance trained on (the
        strongest, in a mix written from nominal up)."""
        out = {}
        for label, formation, feasibility, leader in self.validation:
            cfg = self.env_cfg.replace(formation=formation, feasibility=feasibility, control=control,
                                       disturbance=scaled_disturbance(self.cfg.disturbances[-1]),
                                       leader_deterministic=True)
            out[label] = evaluate_config(cfg, self.cfg.eval_episodes, leader=leader, policy=policy,
                                         seed=self.cfg.eval_seed, device=self.device)
        return out

    def evaluate_policy(self):
        if self.baseline is None:
            self.baseline = self._run_validation(controller_config("ff+pd", self.env_cfg.control), None)
        runs = self._run_validation(self.env_cfg.control, self.learner.policy)
        diffs = [runs[k]["avg_pos_err"] - self.baseline[k]["avg_pos_err"] for k in runs]
        summary = {"avg_pos_err": sum(r["avg_pos_err"] for r in runs.values()) / len(runs),
                   "ff_pd_avg_pos_err": sum(r["avg_pos_err"] for r in self.baseline.values()) / len(runs),
                   "success_rate": min(r["success_rate"] for r in runs.values()),
                   "mean_diff_vs_ff_pd": sum(diffs) / len(diffs), "worst_diff_vs_ff_pd": max(diffs),
                   "episodes": self.cfg.eval_episodes * len(runs)}
        for (label, *_), d in zip(self.validation, diffs):
            key = label.replace(" ", "_")
            summary[f"{key}/avg_pos_err"] = runs[label]["avg_pos_err"]
            summary[f"{key}/diff_vs_ff_pd"] = d
        return summary, (summary["success_rate"], -summary["mean_diff_vs_ff_pd"]), {}

    def best_state(self, summary: dict) -> dict:
        meta = {"frames": self.frames, "updates": self.updates, "wall_s": self.wall, "seed": self.seed,
                "eval_seed": self.cfg.eval_seed, "train": self.cfg.to_dict(),
                "eval": {k: v for k, v in summary.items() if isinstance(v, (int, float))}}
        return shared_policy_state(self.learner, hidden=self.cfg.hidden, env_config=self.env_cfg, meta=meta)

    def learner_state(self) -> dict:
        return self.learner.state_dict()

    def load_learner_state(self, state: dict) -> None:
        self.learner.load_state_dict(state)

    def replay_buffers(self) -> dict:
        return {"shared": self.learner.buffer}

    def in_flight_state(self) -> dict:
        trackers = [{name: getattr(t, name).cpu().clone() for name in ("pos", "spacing", "reward", "t")}
                    for t in self.trackers]
        return {"trackers": trackers, "rows": None if self.rows is None else self.rows.get_state()}

    def load_in_flight_state(self, state: dict) -> None:
        for t, saved in zip(self.trackers, state["trackers"]):
            for name, value in saved.items():
                getattr(t, name).copy_(value)
        if state["rows"] is not None and self.rows is not None:
            self.rows.set_state(state["rows"])

    def postfix(self, summary: dict) -> dict:
        return {"pos_err": f"{summary['avg_pos_err']:.3f}", "ff+pd": f"{summary['ff_pd_avg_pos_err']:.3f}",
                "diff": f"{summary['mean_diff_vs_ff_pd']:+.4f}", "success": f"{summary['success_rate']:.2f}",
                "upd": self.updates}
