"""Config of the per-follower SAC + PER training (paper Table 5, Algorithm 1; SPEC §7)."""
from __future__ import annotations

from dataclasses import dataclass

from .base import ConfigError, LoopConfig, param


@dataclass(frozen=True)
class FollowerSACConfig(LoopConfig):
    """One SAC learner and one prioritised buffer per follower (``learner``: stepped in one batched update or
    one after the other; the same update either way).

    Defaults are the quick preset for a 2-core CPU; ``FOLLOWER_PRESETS["paper"]`` holds Table 5 with
    10 000 episodes.
    """

    num_envs: int = param(16, lo=1, hi=65536, doc="parallel worlds in the collector")
    frames_per_batch: int = param(64, lo=1, hi=10**7, doc="env frames (worlds x steps) per batch; multiple of num_envs")
    updates_per_batch: int = param(4, lo=1, hi=10**5, doc="optimisation steps of every follower after each batch")
    init_random_frames: int = param(0, lo=0, hi=10**9, doc="uniform-random residual frames before learning")
    max_frames: int = param(220_544, lo=0, hi=10**10, doc="stop after this many env frames (0 = no limit; "
                                                         "the default is 13 784 updates per follower)")
    max_episodes: int = param(0, lo=0, hi=10**8, doc="stop after this many finished episodes (0 = no limit)")
    max_minutes: float = param(120.0, lo=0.0, doc="safety cap on wall time [min] (0 = none): reported when it "
                                                  "stops a run, whose result then depends on the machine's speed")
    batch_size: int = param(128, lo=1, hi=10**6, doc="minibatch per follower")
    buffer_size: int = param(800_000, lo=1, hi=10**9, doc="capacity of each follower's buffer")
    gamma: float = param(0.8, lo=0.0, hi=1.0, doc="discount (Table 5: 0.99; the quick preset uses 0.8, the "
                                                    "horizon at which the residual learns: docs/followers.md)")
    tau: float = param(0.005, lo=0.0, hi=1.0, lo_open=True, doc="soft target update rate")
    actor_lr: float = param(3e-5, lo=0.0, lo_open=True, doc="actor learning rate")
    critic_lr: float = param(3e-4, lo=0.0, lo_open=True, doc="critic learning rate")
    alpha_lr: float = param(3e-4, lo=0.0, lo_open=True, doc="temperature learning rate (the table's 'beta')")
    alpha_init: float = param(1.0, lo=0.0, lo_open=True, doc="initial temperature")
    target_entropy: float = param(-1.5, doc="temperature target entropy")
    hidden: int = param(256, lo=1, hi=65536, doc="width of the two hidden layers")
    critic: str = param("mlp", choices=("mlp", "quadratic"),
                        doc="Q-net form: 'mlp' on [s, a] (the paper's) or 'quadratic', V(s) + g(s)'a - a'P(s)a/2 "
                            "(docs/followers.md)")
    actor_init_scale: float = param(0.01, lo=0.0, lo_open=True,
                                    doc="scale of the actor's output layer at init (< 1 starts the residual near 0)")
    bootstrap_leader_end: bool = param(True, doc="value targets bootstrap through episode ends caused by the "
                                             "leader (target reached, region left): only collisions are terminal "
                                             "for the followers, who cannot observe the leader's progress")
    critic_warmup_updates: int = param(2000, lo=0, hi=10**9, doc="updates that train only the critics, the residual held at "
                                                    "its near-zero start (residual RL's critic burn-in)")
    critic_init_from_data: bool = param(True, doc="start the critics' output bias at mean(reward) / (1 - gamma) "
                                                  "of the first stored data (with bootstrap_leader_end)")
    learner: str = param("team", choices=("team", "list"),
                         doc="'team': the followers' learners stacked and updated in one batched step "
                             "(BatchedFollowerTeam); 'list': one after the other (FollowerTeam); same update")
    per_alpha: float = param(0.6, lo=0.0, hi=1.0, doc="priority exponent nu")
    per_beta_start: float = param(0.4, lo=0.0, hi=1.0, doc="importance-weight exponent at the start")
    per_beta_end: float = param(1.0, lo=0.0, hi=1.0, doc="importance-weight exponent at the end of annealing")
    per_beta_updates: int = param(20_000, lo=1, doc="updates over which beta is annealed")
    per_eps: float = param(1e-6, lo=0.0, lo_open=True, doc="priority offset eps in |delta| + eps")
    eval_every_frames: int = param(16_384, lo=1, hi=10**9, doc="deterministic evaluation period [env frames]")
    eval_during_warmup: bool = param(True, doc="evaluate every eval_every_frames from the start; False skips those "
                                               "due while only the critics train (critic_warmup_updates), which "
                                               "measure the first evaluation's residual again, so a short period "
                                               "can follow the residual once it learns (checkpoints keep the period)")
    eval_episodes: int = param(100, lo=1, hi=10**6, doc="episodes per periodic evaluation")
    eval_seed: int = param(12345, lo=0, hi=2**32 - 1, doc="seed of the periodic evaluation episodes")
    keep_buffer: bool = param(False, doc="keep the replay buffer when the run finishes (to extend it later with "
                                         "--resume); off, a finished run folder holds only the learner state")
    threads: int = param(1, lo=0, hi=256, doc="torch threads on CPU (0 = torch's default; 1 is fastest and "
                                                "load-proof on a small busy machine: docs/performance.md)")
    init_actors: str = param("", doc="warm start: a follower policy file (e.g. a shipped residual) whose actors "
                                     "start the training, verified like every checkpoint; its critics start fresh "
                                     "(critic_warmup_updates trains them first); '' = actors from scratch")

    def validate(self) -> None:
        super().validate()
        if self.per_beta_start > self.per_beta_end:
            raise ConfigError(f"FollowerSACConfig.per_beta_start = {self.per_beta_start} must be <= per_beta_end = "
                              f"{self.per_beta_end}")


FOLLOWER_PRESETS: dict[str, FollowerSACConfig] = {
    "quick": FollowerSACConfig(),
    "paper": FollowerSACConfig(num_envs=8, frames_per_batch=8, updates_per_batch=1, max_minutes=0.0, gamma=0.99,
                               max_episodes=10_000, per_beta_updates=1_000_000, eval_every_frames=100_000,
                               eval_episodes=200),
}


@dataclass(frozen=True)
class GeneralFollowerSACConfig(FollowerSACConfig):
    """The formation-general residual (issue 21): one shared SAC learner and one prioritised buffer for the followers
    of random formations of every ``N`` in ``[n_min, n_max]`` (:mod:`hhypidrl.agents.general`).

    One formation env per ``N`` and per disturbance preset, ``num_envs`` worlds each, every world drawing its
    formation from a pool of ``pool_size`` training formations of its ``N`` at each reset
    (:mod:`hhypidrl.formation_sampler`, split ``train``). Frames count follower transitions (a world step of ``N``
    followers is ``N`` frames), so ``frames_per_batch`` must be a multiple of the rows, ``num_envs`` times the sum of
    the ``N`` (times the presets). The learner's fields mean what they mean for the specialists.
    """

    num_envs: int = param(8, lo=1, hi=65536, doc="worlds per formation env (one env per N and disturbance preset)")
    frames_per_batch: int = param(640, lo=1, hi=10**7, doc="follower transitions per batch (rows x steps); a "
                                                           "multiple of the rows")
    updates_per_batch: int = param(16, lo=1, hi=10**5, doc="optimisation steps of the shared learner per batch")
    max_frames: int = param(1_920_000, lo=0, hi=10**10, doc="stop after this many follower transitions (0 = none; "
                                                             "the default is 48 000 updates)")
    max_minutes: float = param(30.0, lo=0.0, doc="safety cap on wall time [min] (0 = none): reported when it "
                                                 "stops a run, whose result then depends on the machine's speed")
    batch_size: int = param(256, lo=1, hi=10**6, doc="minibatch of the shared learner")
    buffer_size: int = param(1_000_000, lo=1, hi=10**9, doc="capacity of the shared buffer [transitions]")
    eval_every_frames: int = param(256_000, lo=1, hi=10**9, doc="validation period [follower transitions]")
    eval_episodes: int = param(50, lo=1, hi=10**6, doc="episodes per validation formation")
    n_min: int = param(2, lo=1, hi=16, doc="fewest followers of the training formations")
    n_max: int = param(6, lo=1, hi=16, doc="most followers of the training formations")
    pool_size: int = param(256, lo=1, hi=1 << 18, doc="training formations per N (train split, drawn once)")
    disturbances: tuple = param(("nominal",), doc="disturbances trained under (one env per N each): preset names, "
                                                  "or NAME:S for the preset scaled by S in [0, 1], e.g. "
                                                  "['nominal', 'disturbed:0.5', 'disturbed']")
    validation_random: int = param(4, lo=0, hi=1000, doc="random validation formations (train split, far from the "
                                                         "pool: never a training or held-out one) beside triangle "
                                                         "and line")

    def validate(self) -> None:
        if self.n_min > self.n_max:
            raise ConfigError(f"GeneralFollowerSACConfig.n_min = {self.n_min} is above n_max = {self.n_max}")
        if not self.disturbances:
            raise ConfigError("GeneralFollowerSACConfig.disturbances must name at least one preset")
        from .disturbance import scaled_disturbance
        for entry in self.disturbances:
            if not isinstance(entry, str):
                raise ConfigError(f"GeneralFollowerSACConfig.disturbances: {entry!r} is not a preset name")
            try:
                scaled_disturbance(entry)
            except ConfigError as err:
                raise ConfigError(f"GeneralFollowerSACConfig.disturbances: {err}") from None
        rows = self.rows
        if self.frames_per_batch % rows:
            raise ConfigError(f"GeneralFollowerSACConfig.frames_per_batch = {self.frames_per_batch} must be a multiple "
                              f"of the rows, num_envs x sum(N) x presets = {rows}")
        super().validate()

    @property
    def rows(self) -> int:
        """Followers stepped together: ``num_envs`` worlds of each ``N`` in ``[n_min, n_max]``, per preset."""
        return self.num_envs * sum(range(self.n_min, self.n_max + 1)) * len(self.disturbances)
