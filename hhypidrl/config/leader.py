"""Configs of the world, the Ackermann leader, its reward and its SAC training (SPEC §1, §2)."""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

from .base import MIN_PHYSICAL, Config, ConfigError, LoopConfig, param
from .formation import FeasibilityConfig


@dataclass(frozen=True)
class WorldConfig(Config):
    """The plane region, time step and episode limit (SPEC §1)."""

    width: float = param(20.0, lo=0.0, lo_open=True, doc="region width W [m]")
    height: float = param(20.0, lo=0.0, lo_open=True, doc="region height H [m]")
    dt: float = param(0.1, lo=0.0, hi=1.0, lo_open=True, doc="time step [s]")
    max_steps: int = param(300, lo=1, doc="episode limit (truncation) [steps]")


@dataclass(frozen=True)
class LeaderConfig(Config):
    """The Ackermann-steering leader (SPEC §2, paper Table 2) and its spawn rule."""

    length: float = param(0.7, lo=0.0, lo_open=True, doc="body length [m]")
    body_width: float = param(0.4, lo=0.0, lo_open=True, doc="body width [m]")
    wheelbase: float = param(0.5, lo=MIN_PHYSICAL, doc="wheelbase L_d [m] (chosen)")
    max_steer: float = param(math.pi / 6, lo=0.0, hi=math.pi / 2, lo_open=True, hi_open=True,
                             doc="max steering angle phi_max [rad]")
    max_steer_rate: float = param(math.pi / 3, lo=0.0, lo_open=True, doc="max steering rate [rad/s]")
    max_speed: float = param(3.0, lo=MIN_PHYSICAL, doc="max speed v_max [m/s]")
    max_accel: float = param(2.0, lo=MIN_PHYSICAL, doc="max acceleration a_max [m/s^2] (chosen)")
    collision_radius: float = param(0.403, lo=0.0, lo_open=True, doc="collision circle radius [m]")
    target_radius: float = param(0.5, lo=0.0, lo_open=True, doc="target reached when D < this [m]")
    spawn_margin: float = param(2.0, lo=0.0, doc="start/target drawn in [margin, W - margin] [m]")
    min_start_target_dist: float = param(8.0, lo=0.0, doc="min start-target distance [m]")
    edge_start_share: float = param(0.0, lo=0.0, hi=1.0, doc="share of starts drawn edge-facing: near the spawn "
                                                             "area's border, heading out of the world, the target "
                                                             "behind (a stress distribution, where a leader under "
                                                             "its followers' acceleration limit fails); 0 = the "
                                                             "paper's uniform starts")
    edge_start_band: float = param(0.5, lo=0.0, lo_open=True, doc="edge-facing starts lie within this distance [m] "
                                                                  "of the spawn area's border")
    edge_start_cone: float = param(math.radians(85), lo=0.0, hi=math.pi / 2, lo_open=True,
                                   doc="edge-facing headings: the nearest edge's outward normal +- this [rad]")


ESCAPE_TRIGGERS = ("zone", "predict")


@dataclass(frozen=True)
class EdgeEscapeConfig(Config):
    """A scripted escape for the leader's hard starts under its followers' acceleration limit
    (:mod:`hhypidrl.agents.escape`): near an edge, heading out (``trigger='zone'``) or wherever the policy itself
    would leave the world within ``horizon`` steps (``'predict'``), slow, with the target behind, it stops while
    steering to full lock toward the target's side, then turns at ``cruise_speed``; the learned policy drives
    everywhere else."""

    zone: float = param(2.6, lo=0.0, lo_open=True, doc="acts within this distance [m] of the world's nearest edge")
    cone: float = param(math.radians(85), lo=0.0, hi=math.pi / 2, lo_open=True,
                        doc="... while the heading is within this [rad] of that edge's outward normal")
    max_speed: float = param(0.6, lo=0.0, lo_open=True, doc="... and the leader slower than this [m/s]")
    cruise_speed: float = param(0.4, lo=0.0, lo_open=True, doc="speed [m/s] the turn accelerates to, then holds")
    accel: float = param(0.1, lo=0.0, hi=1.0, lo_open=True, doc="acceleration command up to cruise_speed "
                                                                "[fraction of a_max]")
    lock_share: float = param(0.95, lo=0.0, hi=1.0, lo_open=True, doc="below this share of max_steer the steering "
                                                                      "is still turning: brake (command -1) meanwhile")
    trigger: str = param("zone", choices=ESCAPE_TRIGGERS,
                         doc="where it acts: 'zone' = within zone of an edge, heading out (the rule of session 16); "
                             "'predict' = wherever the policy's own deterministic rollout over horizon steps leaves "
                             "the world before it reaches the target (no zone, no cone)")
    horizon: int = param(150, lo=1, hi=1000, doc="with trigger='predict': steps [dt each] the policy is rolled "
                                                 "forward (150: every exit of the a_f = 3 leaders on validation "
                                                 "starts, 30-134 steps; docs/acceleration.md)")

    def validate(self) -> None:
        if self.cruise_speed > self.max_speed:
            raise ConfigError(f"EdgeEscapeConfig.cruise_speed = {self.cruise_speed:g} must be <= max_speed = "
                              f"{self.max_speed:g} (the escape would end itself on its way to that speed)")


@dataclass(frozen=True)
class WallShieldConfig(Config):
    """A min-time leader's wall shield (:mod:`hhypidrl.wall_shield`): it takes only moves after which a backup
    (settle into a steady circle, the sharpest the limit lets it hold at one of ``circles`` speeds from
    ``circle_speed`` up) keeps it ``margin`` inside the world, or which it can hold to the target (``hold_steps``);
    where none does, the move whose backup comes nearest."""

    margin: float = param(0.1, lo=0.0, hi=2.0, doc="the backup's path keeps this far [m] inside every edge (covers "
                                                  "the snap to the grid and the support's direction step)")
    circle_speed: float = param(0.4, lo=0.0, hi=3.0, lo_open=True, doc="the slowest speed [m/s] a backup circles "
                                                                      "at (the grid speed nearest it)")
    circles: int = param(4, lo=1, hi=32, doc="circle speeds, evenly from circle_speed to the leader's top speed")
    horizon: int = param(120, lo=1, hi=1000, doc="steps a backup is rolled to settle into its circle")
    directions: int = param(720, lo=8, hi=4096, doc="directions the backups' support function is kept on")
    hold_steps: int = param(40, lo=0, hi=1000, doc="a move the limit lets the leader hold counts as safe where holding "
                                                    "it reaches the target inside the world within these steps")


@dataclass(frozen=True)
class BeamPlanConfig(Config):
    """A min-time leader's whole-episode plan (:mod:`hhypidrl.min_time_plan`): a beam search over its move grid,
    ranked by the table, driven where it is shorter than the leader's own policy on the same grid."""

    width: int = param(1000, lo=1, hi=100_000, doc="nodes kept per level and episode")
    max_steps: int = param(300, lo=1, hi=10_000, doc="the longest plan searched [steps]")
    position_cell: float = param(0.2, lo=0.01, hi=5.0, doc="nodes in the same grid state within one such cell of "
                                                          "(x, y) [m] and of heading are merged")
    heading_cell: float = param(0.05, lo=0.001, hi=1.0, doc="the merge cell's heading size [rad]")
    max_nodes: int = param(32768, lo=1, hi=10_000_000, doc="nodes searched at once (episodes are searched "
                                                          "max_nodes // width at a time)")
    replan: bool = param(True, doc="plan every new target a row of the batch meets; False: only each row's first "
                                   "(all that the evaluators count; the later ones drive by the policy, and new "
                                   "episodes need MinTimeLeader.reset_plans)")


@dataclass(frozen=True)
class LeaderRewardConfig(Config):
    """Leader reward (paper eq. 5-9, SPEC §2).

    ``mode="paper"`` is the paper's reward. ``mode="potential"`` replaces the distance and alignment
    terms by their potential-based form ``gamma * Phi(s') - Phi(s)`` with ``Phi = R_dist + R_align``
    and ``Phi = 0`` at terminal states (Ng et al. 1999): the shaping then sums to a constant along
    any trajectory, so loitering near the target no longer pays (see docs/leader.md).
    """

    mode: str = param("paper", choices=("paper", "potential"), doc="reward form")
    dist_scale: float = param(10.0, doc="R_dist = dist_scale * exp(-dist_decay * D)")
    dist_decay: float = param(0.2, lo=0.0, doc="distance decay [1/m]")
    align_scale: float = param(8.0, doc="R_align = align_scale * max(0, (pi - |psi|) / pi)")
    speed_gain: float = param(0.5, doc="R_speed = speed_gain * v inside the good speed band")
    speed_band_low: float = param(0.3, lo=0.0, hi=1.0, doc="good band lower edge, fraction of v_max")
    speed_band_high: float = param(0.8, lo=0.0, hi=1.0, doc="good band upper edge, fraction of v_max")
    slow_fraction: float = param(0.1, lo=0.0, hi=1.0, doc="'slow' band upper edge, fraction of v_max")
    slow_penalty: float = param(-5.0, doc="reward when v in [stop_speed, slow_fraction * v_max]")
    stop_speed: float = param(0.1, lo=0.0, doc="below this speed [m/s] the stop penalty applies")
    stop_penalty: float = param(-50.0, doc="reward when v < stop_speed")
    steer_coef: float = param(1.0, lo=0.0, doc="R_steer = -steer_coef * |phi_t - phi_{t-1}|")
    time_penalty: float = param(-0.2, doc="R_time per step")
    reach_bonus: float = param(1000.0, doc="added on reaching the target")
    boundary_penalty: float = param(0.0, doc="added on leaving the region (paper: none)")
    gamma: float = param(0.99, lo=0.0, hi=1.0, doc="discount used by the potential-based form")

    def validate(self) -> None:
        if self.speed_band_low > self.speed_band_high:
            raise ConfigError("LeaderRewardConfig.speed_band_low must be <= speed_band_high, got "
                              f"{self.speed_band_low} > {self.speed_band_high}")


@dataclass(frozen=True)
class LeaderEnvConfig(Config):
    """Everything the leader environment needs; ``feasibility`` (off by default) limits its action to what
    a formation can follow (applied by :func:`hhypidrl.envs.make_leader_env`)."""

    world: WorldConfig = field(default_factory=WorldConfig)
    robot: LeaderConfig = field(default_factory=LeaderConfig)
    reward: LeaderRewardConfig = field(default_factory=LeaderRewardConfig)
    feasibility: FeasibilityConfig = field(default_factory=FeasibilityConfig)

    def validate(self) -> None:
        check_spawn(self.world, self.robot)
        if self.feasibility.enabled:     # the limit's slots must be a formation the followers' env would accept
            from ..formations import formation_offsets
            from .follower import check_slots_fit
            formation_offsets(self.feasibility.formation)
            check_slots_fit(self.feasibility.formation, self.world)


MIN_SPAWN_ACCEPTANCE = 0.01


def start_target_acceptance(world: WorldConfig, robot: LeaderConfig) -> float:
    """Share of uniform start/target pairs in the spawn rectangle at least ``min_start_target_dist`` apart
    (Monte Carlo with a fixed generator: the same number every time)."""
    m = robot.spawn_margin
    return _acceptance(world.width - 2 * m, world.height - 2 * m, robot.min_start_target_dist)


@functools.lru_cache(maxsize=64)
def _acceptance(span_x: float, span_y: float, dist: float, samples: int = 20_000) -> float:
    import torch
    g = torch.Generator().manual_seed(0)
    u = torch.rand(samples, 4, generator=g, dtype=torch.float64)
    d = torch.hypot((u[:, 0] - u[:, 1]) * span_x, (u[:, 2] - u[:, 3]) * span_y)
    return float((d >= dist).double().mean())


def check_spawn(world: WorldConfig, robot: LeaderConfig) -> None:
    """The spawn rule must be satisfiable: a spawn area inside the world, and start/target pairs far enough
    apart often enough (>= 1 %) that rejection sampling ends quickly."""
    span = min(world.width, world.height) - 2 * robot.spawn_margin
    if span <= 0:
        raise ConfigError(f"LeaderConfig.spawn_margin = {robot.spawn_margin} leaves no spawn area in a {world.width}"
                          f" x {world.height} world (needs spawn_margin < {min(world.width, world.height) / 2})")
    if robot.min_start_target_dist > 0:
        share = start_target_acceptance(world, robot)
        if share < MIN_SPAWN_ACCEPTANCE:
            m = robot.spawn_margin
            raise ConfigError(f"LeaderConfig.min_start_target_dist = {robot.min_start_target_dist} is met by only "
                              f"{100 * share:.2g} % of start/target pairs in the {world.width - 2 * m:g} x "
                              f"{world.height - 2 * m:g} m spawn area (needs >= {100 * MIN_SPAWN_ACCEPTANCE:g} %); "
                              "lower it or enlarge the world")


@dataclass(frozen=True)
class LeaderSACConfig(LoopConfig):
    """SAC training of the leader (paper Table 1) plus the loop's own knobs.

    The defaults are the quick preset for a 2-core CPU; ``PRESETS["paper"]`` holds Table 1 with
    50 000 episodes.
    """

    num_envs: int = param(8, lo=1, hi=65536, doc="parallel worlds in the collector")
    frames_per_batch: int = param(64, lo=1, hi=10**7, doc="env frames per collector batch (multiple of num_envs)")
    updates_per_batch: int = param(8, lo=1, hi=10**5, doc="gradient updates after each batch")
    init_random_frames: int = param(2048, lo=0, hi=10**9, doc="uniform-random frames before learning")
    max_frames: int = param(160_000, lo=0, hi=10**10, doc="stop after this many env frames (0 = no limit)")
    max_episodes: int = param(0, lo=0, hi=10**8, doc="stop after this many finished episodes (0 = no limit)")
    max_minutes: float = param(30.0, lo=0.0, doc="safety cap on wall time [min] (0 = none): reported when it "
                                                 "stops a run, whose result then depends on the machine's speed")
    stop_success: float = param(0.99, lo=0.0, hi=1.0, doc="validation success rate that counts as 'target met'")
    stop_after_evals: int = param(3, lo=0, hi=1000, doc="stop early once stop_success is met on this many "
                                                        "consecutive evaluations (0 = never stop early)")
    batch_size: int = param(256, lo=1, hi=10**6, doc="minibatch size")
    buffer_size: int = param(800_000, lo=1, hi=10**9, doc="replay buffer capacity")
    gamma: float = param(0.99, lo=0.0, hi=1.0, doc="discount")
    tau: float = param(0.005, lo=0.0, hi=1.0, lo_open=True, doc="soft target update rate")
    actor_lr: float = param(1e-3, lo=0.0, lo_open=True, doc="actor learning rate")
    critic_lr: float = param(1e-3, lo=0.0, lo_open=True, doc="critic learning rate")
    alpha: float = param(0.3, lo=0.0, lo_open=True, doc="entropy temperature (initial if learned)")
    learn_alpha: bool = param(False, doc="learn alpha toward -dim(A) (paper: fixed)")
    alpha_lr: float = param(3e-4, lo=0.0, lo_open=True, doc="alpha learning rate if learned")
    hidden: int = param(256, lo=1, hi=65536, doc="width of the two hidden layers")
    eval_every_frames: int = param(4096, lo=1, hi=10**9, doc="deterministic evaluation period [env frames]")
    eval_episodes: int = param(200, lo=1, hi=10**6, doc="episodes per periodic evaluation")
    eval_seed: int = param(12345, lo=0, hi=2**32 - 1, doc="seed of the periodic evaluation episodes")
    keep_success_cap: float = param(1.0, lo=0.0, hi=1.0, lo_open=True,
                                    doc="best.pt is the evaluation with the highest min(success, cap), ties broken "
                                        "by fewer steps: 1 keeps the best success; below 1, once the cap is met, "
                                        "the fastest such policy")
    keep_buffer: bool = param(False, doc="keep the replay buffer when the run finishes (to extend it later with "
                                         "--resume); off, a finished run folder holds only the learner state")
    threads: int = param(1, lo=0, hi=256, doc="torch threads on CPU (0 = torch's default; 1 is fastest and "
                                                "load-proof on a small busy machine: docs/performance.md)")
    init_actor: str = param("", doc="warm start: a leader policy file (e.g. a shipped leader) whose actor starts the "
                                    "training, verified like every checkpoint; one trained on a narrower observation "
                                    "(without the limit features this run adds) reads the new features with zero "
                                    "weights, so it acts as before; its critics start fresh; '' = from scratch")
    critic_warmup_updates: int = param(0, lo=0, hi=10**9, doc="updates that train only the critics, the actor held "
                                                              "as it is (for a warm start)")
    eval_during_warmup: bool = param(True, doc="evaluate every eval_every_frames from the start; False skips those "
                                               "due while only the critics train (critic_warmup_updates), which "
                                               "would measure the first evaluation's actor again (checkpoints keep "
                                               "the period; skipped evaluations do not count toward stop_after_evals)")
    bc_weight: float = param(0.0, lo=0.0, hi=1e6, doc="behaviour-cloning weight of a fine-tune: adds bc_weight times "
                                                      "the mean squared distance between the actor's deterministic "
                                                      "action and init_actor's to the actor loss, so the policy moves "
                                                      "off its start only where the critic insists (TD3+BC's term); "
                                                      "needs init_actor; 0 = off")
    bc_escape: bool = param(False, doc="the behaviour-cloning reference is init_actor with the scripted edge escape "
                                       "on top (hhypidrl.agents.escape, default EdgeEscapeConfig): the fine-tune "
                                       "distils the escape into the policy; needs bc_weight > 0")
    train_spawn_margin: float = param(0.0, lo=0.0, doc="spawn margin [m] of the training worlds only (0 = the env's "
                                                       "LeaderConfig.spawn_margin): a smaller one starts more episodes "
                                                       "near the world's edge, where a leader under its followers' "
                                                       "acceleration limit fails; validation and tests keep the env's")
    train_edge_start_share: float = param(0.0, lo=0.0, hi=1.0, doc="share of the training worlds' starts drawn "
                                                                   "edge-facing (LeaderConfig.edge_start_share; 0 = "
                                                                   "the env's): the starts a leader under its "
                                                                   "followers' acceleration limit fails, seen more "
                                                                   "often; validation and tests keep the env's")

    def validate(self) -> None:
        super().validate()
        if self.bc_weight > 0 and not self.init_actor:
            raise ConfigError(f"LeaderSACConfig.bc_weight = {self.bc_weight:g} clones init_actor's actions: give "
                              "init_actor (a leader policy file)")
        if self.bc_escape and self.bc_weight <= 0:
            raise ConfigError("LeaderSACConfig.bc_escape clones the edge escape through the behaviour-cloning term: "
                              "give bc_weight > 0")


LEADER_PRESETS: dict[str, LeaderSACConfig] = {
    "quick": LeaderSACConfig(),
    "paper": LeaderSACConfig(num_envs=8, frames_per_batch=8, updates_per_batch=1, init_random_frames=10_000,
                             max_frames=0, max_episodes=50_000, max_minutes=0.0, eval_every_frames=50_000,
                             stop_after_evals=0),
}
