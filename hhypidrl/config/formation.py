"""Configs of the formation geometry (SPEC §4) and of the leader's formation-feasibility limit (issue 12)."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from .base import Config, ConfigError, param


@dataclass(frozen=True)
class FormationConfig(Config):
    """Formation slots in the leader frame (SPEC §4): a named pattern or an explicit list.

    ``offsets`` (a tuple of ``(X, Y)`` pairs) overrides ``name`` when given.
    """

    name: str = param("triangle", choices=("triangle", "line", "square", "rectangle", "v", "wedge", "diamond"),
                      doc="named formation (see hhypidrl.formations)")
    spacing: float = param(2.0, lo=0.0, lo_open=True, doc="length scale of the named formations [m]")
    offsets: tuple = param((), doc="explicit offsets ((X, Y), ...) in the leader frame; overrides name")
    r_norm: float = param(2.0, lo=0.0, lo_open=True, doc="observation normaliser of positions r_norm [m]")

    def validate(self) -> None:
        for k, o in enumerate(self.offsets):
            if not (isinstance(o, (tuple, list)) and len(o) == 2):
                raise ConfigError(f"FormationConfig.offsets[{k}] must be an (X, Y) pair, got {o!r}")

    @classmethod
    def check_given(cls, name: str, value) -> None:
        """An explicitly given empty ``offsets`` is refused: the default ``()`` means "the slots of ``name``", so
        an empty list given on purpose would silently become the named formation."""
        if name == "offsets" and isinstance(value, (list, tuple)) and len(value) == 0:
            raise ConfigError("FormationConfig.offsets is empty: give at least one (X, Y) slot, or leave offsets "
                              "out to use the named formation (FormationConfig.name)")

    def slots(self) -> list:
        """The slots ``[(X, Y), ...]`` as given: the explicit ``offsets``, else those of ``name`` at ``spacing``
        (unchecked: :func:`hhypidrl.formations.validate_offsets` checks them)."""
        if self.offsets:
            return list(self.offsets)
        from ..formations import named_offsets
        return named_offsets(self.name, self.spacing)

    @classmethod
    def from_arg(cls, text: str) -> "FormationConfig":
        """A formation from a command-line value: a name (``triangle``), a JSON object of fields
        (``'{"offsets": [[-2, 0], [-4, 1]]}'``), or the path of a JSON file holding one. Text that starts with
        ``{`` is JSON (never looked up as a file: a long one is no file name the system accepts)."""
        choices = dict(cls.__dataclass_fields__["name"].metadata)["choices"]
        if text in choices:
            return cls(name=text)
        source = text
        if not text.lstrip().startswith("{"):
            try:
                is_file = Path(text).is_file()
            except (OSError, ValueError):              # a name too long for the system, a NUL byte
                is_file = False
            if is_file:
                try:
                    source = Path(text).read_text()
                except (OSError, UnicodeDecodeError) as err:
                    raise ConfigError(f"formation file {text!r} cannot be read: {err}") from None
        try:
            data = json.loads(source)
        except json.JSONDecodeError:
            raise ConfigError(f"formation {text!r} is neither a name {choices}, a JSON object, "
                              "nor a JSON file") from None
        if not isinstance(data, dict):
            raise ConfigError(f"formation {text!r}: the JSON must be an object of FormationConfig fields")
        for key, value in data.items():
            cls.check_given(key, value)
        return cls.from_dict(data)


@dataclass(frozen=True)
class RandomFormationConfig(Config):
    """Random formations for training and testing formation-general followers (issue 21;
    :mod:`hhypidrl.formation_sampler`).

    ``N`` uniform in ``[n_min, n_max]``; each slot uniform in area over the sector ``min_distance`` to
    ``max_distance`` behind the leader, within ``max_bearing_deg`` of straight behind; slots at least
    ``min_separation`` apart. The defaults are at the scale of the named formations: their slots are 2–6 m from the
    leader, at most 45 deg off straight behind and at least 2 m apart.
    """

    n_min: int = param(2, lo=1, hi=16, doc="fewest followers")
    n_max: int = param(6, lo=1, hi=16, doc="most followers")
    min_separation: float = param(2.0, lo=0.0, lo_open=True, hi=20.0, doc="least distance between two slots [m]")
    min_distance: float = param(2.0, lo=0.0, lo_open=True, hi=20.0, doc="least slot distance from the leader [m]")
    max_distance: float = param(6.0, lo=0.0, lo_open=True, hi=20.0, doc="largest slot distance from the leader [m]")
    max_bearing_deg: float = param(90.0, lo=0.0, hi=180.0,
                                   doc="largest angle between a slot and straight behind the leader [deg]")
    tries: int = param(1000, lo=1, hi=1_000_000, doc="rejection-sampling draws per slot before giving up")

    def validate(self) -> None:
        if self.n_min > self.n_max:
            raise ConfigError(f"RandomFormationConfig.n_min = {self.n_min} is above n_max = {self.n_max}")
        if self.min_distance > self.max_distance:
            raise ConfigError(f"RandomFormationConfig.min_distance = {self.min_distance} is above max_distance = "
                              f"{self.max_distance}")


@dataclass(frozen=True)
class FeasibilityConfig(Config):
    """The leader drives only what its followers can follow (an option beyond the paper; off by default).

    With ``enabled``, each leader action is limited (:mod:`hhypidrl.feasibility`) so that after the
    step every slot of ``formation`` moves at most ``kappa * follower_max_speed``:
    ``|v e_x + omega J r_i| <= kappa v_f,max`` with the step's speed ``v`` and yaw rate
    ``omega = v tan(phi) / L_d``. ``gives_way`` says what yields when the command is infeasible.
    """

    enabled: bool = param(False, doc="limit the leader's action (False: the paper's leader, unchanged)")
    kappa: float = param(0.9, lo=0.0, hi=1.0, lo_open=True, doc="margin kappa: slot speeds <= kappa v_f,max")
    follower_max_speed: float = param(5.4, lo=0.0, lo_open=True, doc="follower speed limit v_f,max [m/s]")
    formation: FormationConfig = field(default_factory=FormationConfig)
    gives_way: str = param("speed", choices=("speed", "steering"),
                           doc="'speed': keep the steering target and cap the speed (braking at most at a_max), "
                               "limiting the steering only where that is not enough; 'steering': keep the "
                               "commanded speed and limit the steering target (the speed comes down only where "
                               "no reachable steering angle is feasible)")
    observe: bool = param(False, doc="append [phi, phi_lo, phi_hi] / phi_max to the leader observation: the "
                                     "steering angle and the feasible steering interval at the current speed (with "
                                     "follower_max_accel also the room of hhypidrl.accel_feasibility.accel_limit_features)")
    follower_max_accel: float = param(0.0, lo=0.0, hi=1000.0,
                                      doc="follower acceleration limit a_f [m/s^2] the leader must respect too (SPEC "
                                          "§13, issue 19): no slot's velocity changes by more than kappa_accel a_f dt "
                                          "per step; 0 = off (speed limit only)")
    kappa_accel: float = param(0.9, lo=0.0, hi=1.0, lo_open=True,
                               doc="margin kappa_a of the acceleration limit: slot velocity changes <= kappa_a a_f dt")
    accel_hold_share: float = param(0.5, lo=0.0, hi=1.0, lo_open=True,
                                    doc="share eta of the acceleration budget a steady hold of the next state may use "
                                        "(a turn's centripetal part), so that any change keeps (1 - eta) of it")
    accel_axis_fallback: bool = param(False, doc="where the straight-line search toward the command finds no "
                                                 "feasible move at all (a trap on the hold bound: at full lock, "
                                                 "asked to speed up and unlock together), also search along the "
                                                 "steering alone and the speed alone and keep the point nearest the "
                                                 "command; off = the limit the shipped leaders were trained under")

    def validate(self) -> None:
        if not isinstance(self.formation, FormationConfig):
            raise ConfigError(f"FeasibilityConfig.formation must be a FormationConfig, got "
                              f"{type(self.formation).__name__}")
        if self.observe and not self.enabled:
            raise ConfigError("FeasibilityConfig.observe = True needs enabled = True (the features describe the limit)")

        if self.follower_max_accel > 0 and not self.enabled:
            raise ConfigError("FeasibilityConfig.follower_max_accel > 0 needs enabled = True (it extends the limit)")

    @property
    def max_slot_speed(self) -> float:
        """``kappa v_f,max`` [m/s]: the speed no slot may exceed."""
        return self.kappa * self.follower_max_speed

    @property
    def accel_enabled(self) -> bool:
        """Whether the limit includes the slots' acceleration (``follower_max_accel > 0``)."""
        return self.follower_max_accel > 0

    @property
    def max_slot_accel(self) -> float:
        """``kappa_accel a_f`` [m/s^2]: the acceleration no slot may ask of its follower."""
        return self.kappa_accel * self.follower_max_accel

    @property
    def n_features(self) -> int:
        """How many values the limit appends to the leader observation: 0, 3 (speed limit), 7 (and acceleration)."""
        return 0 if not self.observe else 3 + (4 if self.accel_enabled else 0)
