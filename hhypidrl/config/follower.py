"""Configs of the omnidirectional followers, formations, the HM-DRL control law, the follower
reward and the formation environment (SPEC §3-§7)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from .base import MIN_PHYSICAL, Config, ConfigError, param
from .disturbance import DisturbanceConfig
from .formation import FeasibilityConfig, FormationConfig
from .leader import LeaderConfig, WorldConfig, check_spawn


@dataclass(frozen=True)
class FollowerConfig(Config):
    """Omnidirectional follower (SPEC §3, paper Table 4), its collision rule and spawn rule."""

    radius: float = param(0.24, lo=0.0, lo_open=True, doc="body radius [m]")
    wheel_radius: float = param(0.06, lo=0.0, lo_open=True, doc="wheel radius [m]")
    wheel_to_centre: float = param(0.192, lo=0.0, lo_open=True, doc="wheel-to-centre distance [m]")
    max_speed: float = param(5.4, lo=MIN_PHYSICAL, doc="max speed v_f,max [m/s]")
    saturation: str = param("speed", choices=("speed", "wheels"),
                            doc="'speed': scale the world velocity to max_speed; 'wheels': scale so no wheel "
                                "exceeds max_wheel_speed")
    max_wheel_speed: float = param(90.0, lo=0.0, lo_open=True,
                                   doc="wheel limit [rad/s] for saturation='wheels' (default max_speed / wheel_radius)")
    collide_follower: float = param(0.48, lo=0.0, doc="follower-follower collision below this centre distance [m]")
    collide_leader: float = param(0.643, lo=0.0, doc="follower-leader collision below this centre distance [m]")
    spawn_radius: float = param(1.0, lo=0.0, doc="spawn: slot plus a uniform point in a disc of this radius [m]")
    max_accel: float = param(0.0, lo=0.0, hi=1000.0,
                             doc="follower acceleration limit a_f [m/s^2] in the actuator (SPEC §13, issue 19): "
                                 "v <- v + clip(v_cmd - v, |.| <= a_f dt); 0 = off, the paper's instant velocity")

    @property
    def accel_limited(self) -> bool:
        """Whether the actuator limits the followers' acceleration (``max_accel > 0``)."""
        return self.max_accel > 0


@dataclass(frozen=True)
class ControlConfig(Config):
    """HM-DRL control law ``v_local = v_ff + v_pd + v_rl`` (SPEC §5, paper §IV-B).

    Switching parts off gives every ablation case of paper Table 7 as a config.
    """

    use_ff: bool = param(True, doc="include the physical feed-forward v_ff")
    use_pd: bool = param(True, doc="include the PD feedback v_pd")
    use_rl: bool = param(True, doc="include the learned residual v_rl = a_scaling * action")
    kp: float = param(5.0, lo=0.0, doc="proportional gain K_p [1/s]")
    kd: float = param(1.5, lo=0.0, doc="derivative gain K_d")
    derivative: str = param("filtered", choices=("filtered", "raw"),
                            doc="'filtered': first-order filtered backward difference (stable); "
                                "'raw': the paper's backward difference (unstable at K_d=1.5, dt=0.1)")
    filter_tau: float = param(0.1, lo=0.0, lo_open=True, doc="derivative filter time constant T_f [s]")
    ff_signs: str = param("derived", choices=("derived", "paper"),
                          doc="signs of the centripetal and Euler terms: rigid-body derivation or paper print")
    ff_centripetal_scale: float = param(0.5, lo=0.0, hi=2.0,
                                        doc="c in v_cen = -c w^2 r dt: 0.5 is exact for a step of constant "
                                            "velocity, 1.0 the magnitude the paper and SPEC print")
    ff_source: str = param("backward", choices=("backward", "intent"),
                           doc="leader motion the feed-forward uses: 'backward' (the paper's): v_t and backward "
                               "differences omega_t, alpha_t; 'intent': the leader's commanded step (its speed and "
                               "yaw rate after this step's action), broadcast to the followers, in the exact "
                               "one-step slot displacement (hhypidrl.control.feedforward_intent)")
    a_scaling: float = param(1.0, lo=0.0, doc="residual scale a_scaling [m/s]")
    residual_hold: int = param(1, lo=1, hi=50, doc="steps each residual is held (action repeat; 1 = the paper's, "
                                                   "a new residual every step; FF + PD act every step)")
    feedback: str = param("pd", choices=("pd", "sqrt"),
                          doc="'pd': the paper's PD; 'sqrt': the square-root controller for a finite acceleration "
                              "(SPEC §13, issue 19; hhypidrl.control.sqrt_law): the speed toward the slot is "
                              "K_p |e| near it and sqrt(2 a_fb |e|) farther, so it can always brake in time")
    law_accel: float = param(0.0, lo=0.0, hi=1000.0,
                             doc="acceleration a_f [m/s^2] the 'sqrt' law plans with (0 = the follower's max_accel)")
    brake_share: float = param(0.9, lo=0.0, hi=1.0, lo_open=True,
                               doc="share of the acceleration the feed-forward's own change leaves that the 'sqrt' "
                                   "law's braking curve assumes: a_fb = max(brake_share (a_f - |dv_ff| / dt), "
                                   "brake_floor a_f)")
    brake_floor: float = param(0.5, lo=0.0, hi=1.0,
                               doc="the least share of a_f the 'sqrt' law's braking curve assumes")
    preview_horizon: int = param(0, lo=0, hi=50,
                                 doc="H > 0: the feed-forward and feedback are replaced by the preview law (issue 19, "
                                     "hhypidrl.preview): the leader broadcasts its next H planned steps, each follower "
                                     "solves the certified floor's problem over its slot's next H positions (and "
                                     "preview_extrapolate more) and sends the first velocity; 0 = off")
    preview_extrapolate: int = param(20, lo=0, hi=200,
                                     doc="steps past the preview the preview law plans over, its slot carrying on at "
                                         "the last previewed step's velocity (so a short window does not overshoot)")
    preview_iters: int = param(200, lo=1, hi=10000, doc="ADMM iterations of the preview law's solver per step")
    leader_estimator: str = param("none", choices=("none", "predict", "kalman"),
                                  doc="leader state over a delayed, noisy link (issue 20, hhypidrl.leader_estimator): "
                                      "'none' uses the message as received; 'predict' rolls it forward over the "
                                      "delay with the broadcast commands; 'kalman' filters it first (an EKF with "
                                      "the commands as input). Acts only where leader sensing disturbances are on")
    leader_plan: bool = param(False, doc="the leader broadcasts its next k commands with each message (its own "
                                         "policy and limits rolled forward; k = leader_delay): the estimator "
                                         "rolls over them and the intent feed-forward uses the one for now, "
                                         "instead of holding the newest received command")
    disturbance_observer: bool = param(False, doc="the followers estimate their own gain error and drift from what "
                                                  "they sent and how they moved (recursive least squares, "
                                                  "hhypidrl.disturbance_observer) and invert it, and the lag of "
                                                  "observer_lag_tau (issue 20)")
    observer_forgetting: float = param(0.99, lo=0.5, hi=1.0, doc="forgetting factor of the observer's least "
                                                                 "squares (0.99: a memory of about 10 s)")
    observer_p0: float = param(1.0, lo=0.0, hi=1e6, lo_open=True, doc="prior (and largest) covariance of the "
                                                                       "observer's estimate")
    observer_lag_tau: float = param(0.0, lo=0.0, hi=10.0, doc="actuator lag time constant [s] the observer's motor "
                                                              "model assumes and its lead term inverts (0: none)")
    kalman_pos_std: float = param(0.02, lo=0.0, hi=10.0, lo_open=True,
                                  doc="leader position noise per axis [m] the 'kalman' estimator assumes (R)")
    kalman_heading_std: float = param(0.005, lo=0.0, hi=3.0, lo_open=True,
                                      doc="leader heading noise [rad] the 'kalman' estimator assumes (R)")
    kalman_process_pos_std: float = param(0.002, lo=0.0, hi=10.0,
                                          doc="per-step position uncertainty [m] of the leader model (Q): slip")
    kalman_process_heading_std: float = param(0.001, lo=0.0, hi=3.0,
                                              doc="per-step heading uncertainty [rad] of the leader model (Q)")

    def validate(self) -> None:
        if not (self.use_ff or self.use_pd or self.use_rl):
            raise ConfigError("ControlConfig: at least one of use_ff, use_pd, use_rl must be True")
        if self.preview_horizon and not (self.use_ff and self.use_pd):
            raise ConfigError("ControlConfig.preview_horizon > 0 replaces the feed-forward and the feedback together: "
                              "it needs use_ff = use_pd = True (preview_horizon = 0 switches it off)")


@dataclass(frozen=True)
class FollowerRewardConfig(Config):
    """Per-follower reward (SPEC §7, paper §IV-B)."""

    pos_scale: float = param(8.0, doc="R_pos = C_pos exp(-k_pos e)")
    pos_decay: float = param(2.0, lo=0.0, doc="k_pos [1/m]")
    spacing_scale: float = param(4.0, doc="R_spacing = C_spacing exp(-k_spacing e_dist)")
    spacing_decay: float = param(3.0, lo=0.0, doc="k_spacing [1/m]")
    holding_scale: float = param(6.0, doc="R_holding = C_holding exp(-k_holding e^2) if e < tau_holding")
    holding_decay: float = param(10.0, lo=0.0, doc="k_holding [1/m^2]")
    holding_radius: float = param(0.3, lo=0.0, doc="tau_holding [m]")
    progress_scale: float = param(3.0, doc="R_progress = C_progress max(0, e_{t-1} - e_t)")
    proximity_scale: float = param(6.0, lo=0.0, doc="C_prox of the soft collision penalty")
    safe_dist_leader: float = param(1.8, lo=0.0, lo_open=True, doc="d_safe,L [m]")
    safe_dist_follower: float = param(2.25, lo=0.0, lo_open=True, doc="d_safe,F [m]")
    collision_penalty: float = param(-100.0, doc="to every follower on a collision (episode ends)")
    arrival_bonus: float = param(50.0, doc="to each follower within arrival_radius when the leader reaches its target")
    arrival_radius: float = param(0.5, lo=0.0, doc="position error bound for the arrival bonus [m]")


@dataclass(frozen=True)
class FormationEnvConfig(Config):
    """Everything the formation environment needs. ``feasibility`` (off by default) limits the leader's
    action inside the env to what *its* ``formation`` and ``follower_max_speed`` allow; recipes set them
    to this env's formation and follower."""

    world: WorldConfig = field(default_factory=WorldConfig)
    leader: LeaderConfig = field(default_factory=LeaderConfig)
    follower: FollowerConfig = field(default_factory=FollowerConfig)
    formation: FormationConfig = field(default_factory=FormationConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    reward: FollowerRewardConfig = field(default_factory=FollowerRewardConfig)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    feasibility: FeasibilityConfig = field(default_factory=FeasibilityConfig)
    leader_deterministic: bool = param(True, doc="run the leader policy deterministically (False: sample it)")
    success_window: float = param(0.3, lo=0.0, hi=1.0, lo_open=True, doc="final fraction of steps checked by the success rule")
    success_threshold: float = param(0.5, lo=0.0, doc="success: mean position and spacing error below this [m]")
    spawn_tries: int = param(100, lo=1, doc="resampling rounds for a collision-free follower spawn")

    def validate(self) -> None:
        check_spawn(self.world, self.leader)
        ctl = self.control
        for name, on in (("feedback = 'sqrt'", ctl.feedback == "sqrt"), ("preview_horizon > 0", ctl.preview_horizon > 0)):
            if on and not (ctl.law_accel > 0 or self.follower.accel_limited):
                raise ConfigError(f"ControlConfig.{name} needs an acceleration to plan with: set "
                                  "follower.max_accel > 0 or control.law_accel > 0")
        if ctl.preview_horizon and (self.disturbance.sensing_enabled or not self.leader_deterministic):
            raise ConfigError("ControlConfig.preview_horizon > 0 needs the leader's plan exactly: a deterministic "
                              "leader (leader_deterministic = True) and no leader sensing disturbances (the plan "
                              "over a delayed link is not built)")
        check_slots_fit(self.formation, self.world)

    @property
    def omega_norm(self) -> float:
        """Leader angular-rate normaliser ``v_max tan(phi_max) / L_d`` [rad/s] (SPEC §6)."""
        return self.leader.max_speed * math.tan(self.leader.max_steer) / self.leader.wheelbase


def check_slots_fit(formation: FormationConfig, world: WorldConfig) -> None:
    """Every slot must be closer to the leader than half the world's diagonal, ``sqrt(W^2 + H^2) / 2``: a slot
    farther away lies outside the world at every heading of a leader at its centre, and tracking it measures only
    how far off the world it is (``{"spacing": 1000}`` gave an AvgPosErr of 2 km). Every named formation at its
    default spacing (slots at most 6 m away) fits the default 20 x 20 m world (14.1 m) with room to spare."""
    reach = math.hypot(world.width, world.height) / 2
    try:
        slots = [(float(x), float(y)) for x, y in formation.slots()]
    except (TypeError, ValueError):                  # malformed offsets: validate_offsets names them
        return
    for i, (x, y) in enumerate(slots):
        d = math.hypot(x, y)
        if math.isfinite(d) and d >= reach:
            where = (f"FormationConfig.offsets[{i}] = ({x:g}, {y:g}) is" if formation.offsets else
                     f"FormationConfig.spacing = {formation.spacing:g} puts slot {i} of the {formation.name} "
                     f"({x:.4g}, {y:.4g})")
            fix = "" if formation.offsets else "lower FormationConfig.spacing or "
            raise ConfigError(f"{where} {d:.4g} m from the leader: the formation cannot fit in the world, every "
                              f"slot must be closer to the leader than half the diagonal of the {world.width:g} x "
                              f"{world.height:g} m world ({reach:.3g} m); {fix}enlarge WorldConfig.width / height")
