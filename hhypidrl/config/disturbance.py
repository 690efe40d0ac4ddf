"""Config of the disturbance suite of the formation environment (SPEC §9; docs/disturbances.md).

Every part is sized by one number and is off at 0. The per-episode draws (gain factors, drift
direction) and the per-step noise come from the environment's generator.
"""
from __future__ import annotations

from dataclasses import dataclass

from .base import Config, ConfigError, param


@dataclass(frozen=True)
class DisturbanceConfig(Config):
    """Follower actuation and leader-sensing disturbances; all off by default (nominal)."""

    lag_tau: float = param(0.0, lo=0.0, hi=10.0,
                           doc="follower actuator time constant tau [s]: exact discrete first-order lag "
                               "v <- v + (1 - exp(-dt/tau)) (v_target - v) (0 = off)")
    gain_spread: float = param(0.0, lo=0.0, hi=1.0, hi_open=True,
                               doc="per-follower actuator gain factor ~ U[1 - g, 1 + g], drawn per episode (0 = off)")
    velocity_noise: float = param(0.0, lo=0.0, hi=10.0,
                                  doc="std of Gaussian follower velocity noise, per axis, follower and step [m/s] (0 = off)")
    drift_speed: float = param(0.0, lo=0.0, hi=10.0,
                               doc="constant world-frame drift ('wind') on every follower [m/s]; direction uniform, "
                                   "drawn per episode and shared by a world's followers (0 = off)")
    leader_pos_noise: float = param(0.0, lo=0.0, hi=10.0,
                                    doc="std of Gaussian noise on the leader position the followers sense [m] (0 = off)")
    leader_heading_noise: float = param(0.0, lo=0.0, hi=3.0,
                                        doc="std of Gaussian noise on the leader heading the followers sense [rad] (0 = off)")
    leader_speed_noise: float = param(0.0, lo=0.0, hi=10.0,
                                      doc="std of Gaussian noise on the leader speed the followers sense [m/s] (0 = off)")
    leader_delay: int = param(0, lo=0, hi=50, doc="steps by which the sensed leader state lags the true one (0 = off)")

    @property
    def actuation_enabled(self) -> bool:
        """Whether any follower actuation part (lag, gain, noise, drift) is on."""
        return bool(self.lag_tau or self.gain_spread or self.velocity_noise or self.drift_speed)

    @property
    def sensing_enabled(self) -> bool:
        """Whether any leader-sensing part (noise, delay) is on."""
        return bool(self.leader_pos_noise or self.leader_heading_noise or self.leader_speed_noise or self.leader_delay)

    @property
    def enabled(self) -> bool:
        return self.actuation_enabled or self.sensing_enabled


DISTURBANCE_PRESETS: dict[str, DisturbanceConfig] = {
    "nominal": DisturbanceConfig(),
    "disturbed": DisturbanceConfig(lag_tau=0.15, gain_spread=0.1, velocity_noise=0.05, drift_speed=0.3,
                                   leader_pos_noise=0.02, leader_heading_noise=0.005, leader_speed_noise=0.05,
                                   leader_delay=1),
    # beyond every range of "disturbed" (issue 20): for testing what was tuned on "disturbed", never for tuning
    "harsh": DisturbanceConfig(lag_tau=0.3, gain_spread=0.2, velocity_noise=0.08, drift_speed=0.5,
                               leader_pos_noise=0.04, leader_heading_noise=0.01, leader_speed_noise=0.1,
                               leader_delay=3),
}


def disturbance_preset(name: str) -> DisturbanceConfig:
    """The named preset (``nominal``, ``disturbed``); an unknown name raises ``ConfigError``."""
    if name not in DISTURBANCE_PRESETS:
        raise ConfigError(f"unknown disturbance preset {name!r}; known: {sorted(DISTURBANCE_PRESETS)}")
    return DISTURBANCE_PRESETS[name]


def scaled_disturbance(entry: str) -> DisturbanceConfig:
    """``"NAME"`` (a preset) or ``"NAME:S"``: the preset with every part scaled by ``S`` in ``[0, 1]`` (the delay
    rounded half up), for training mixes that span ``nominal`` ... ``disturbed`` (issue 21). One line naming the entry
    if it is not one."""
    name, sep, raw = entry.partition(":")
    preset = disturbance_preset(name)
    if not sep:
        return preset
    try:
        scale = float(raw)
    except ValueError:
        scale = float("nan")
    if not 0.0 <= scale <= 1.0:
        raise ConfigError(f"disturbance {entry!r}: the scale after ':' must be a number in [0, 1], got {raw!r}")
    fields = {k: v * scale for k, v in preset.to_dict().items() if k != "leader_delay"}
    return DisturbanceConfig(**fields, leader_delay=int(preset.leader_delay * scale + 0.5))
