"""Validated, typed configuration dataclasses.

Every parameter is declared once, as a dataclass field whose metadata holds its allowed range or
choices. Construction validates every field and raises ``ConfigError`` naming the field, the value
and what is allowed; nothing is clamped silently. Floats must be finite and, where a field declares
no bound, within ``±MAX_MAGNITUDE``. Unknown keys in ``from_dict`` are rejected.
"""
from __future__ import annotations

import dataclasses
import json
import math
import typing
from dataclasses import dataclass, field
from typing import Any


class ConfigError(ValueError):
    """A configuration value is out of its allowed range, of the wrong type, or unknown."""


MAX_MAGNITUDE = 1e6
"""Bound on every float field that declares no bound of its own: no quantity here (metres, seconds, gains,
rates, rewards) means anything beyond it, and values like ``1e30`` only overflow into NaN metrics."""
# the least speed, acceleration or length a robot parameter may take: observation normalisers and yaw rates divide
# by them, and 1e-300 m/s overflowed the replay sampler (issue 22)
MIN_PHYSICAL = 1e-3


def param(default: Any, *, lo: float | None = None, hi: float | None = None,
          lo_open: bool = False, hi_open: bool = False, choices: tuple | None = None,
          doc: str = "") -> Any:
    """Declare a config field with its default and its allowed range (``[lo, hi]`` unless open)."""
    meta = {"lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open, "choices": choices, "doc": doc}
    return field(default=default, metadata=meta)


def _range_text(m: dict) -> str:
    lo = "-inf" if m["lo"] is None else repr(m["lo"])
    hi = "inf" if m["hi"] is None else repr(m["hi"])
    return f"{'(' if m['lo_open'] or m['lo'] is None else '['}{lo}, {hi}{')' if m['hi_open'] or m['hi'] is None else ']'}"


@dataclass(frozen=True)
class Config:
    """Base class: validates every field on construction."""

    def __post_init__(self) -> None:
        hints = typing.get_type_hints(type(self))
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            name = f"{type(self).__name__}.{f.name}"
            hint = hints.get(f.name)
            if isinstance(hint, type) and issubclass(hint, Config):
                if not isinstance(value, hint):
                    raise ConfigError(f"{name} must be a {hint.__name__}, got {value!r}")
                continue
            if hint is tuple:
                if not isinstance(value, (tuple, list)):
                    raise ConfigError(f"{name} must be a tuple, got {value!r}")
                object.__setattr__(self, f.name, tuple(tuple(v) if isinstance(v, list) else v for v in value))
                value = getattr(self, f.name)
            if hint is str and not isinstance(value, str):
                raise ConfigError(f"{name} must be a string, got {value!r}")
            if hint is bool and not isinstance(value, bool):
                note = " (overrides take JSON: true / false)" if value in ("True", "False") else ""
                raise ConfigError(f"{name} must be a bool, got {value!r}{note}")
            if hint is int and (isinstance(value, bool) or not isinstance(value, int)):
                raise ConfigError(f"{name} must be an int, got {value!r}")
            if hint is float:
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise ConfigError(f"{name} must be a number, got {value!r}")
                if not math.isfinite(value):
                    raise ConfigError(f"{name} must be a finite number, got {value!r}")
                object.__setattr__(self, f.name, float(value))
                value = float(value)
            m = f.metadata
            if not m:
                continue
            if m.get("choices") is not None and value not in m["choices"]:
                raise ConfigError(f"{name} must be one of {m['choices']}, got {value!r}")
            lo, hi = m.get("lo"), m.get("hi")
            if hint is float:
                lo = -MAX_MAGNITUDE if lo is None else lo
                hi = MAX_MAGNITUDE if hi is None else hi
                m = {**m, "lo": lo, "hi": hi}
            if lo is not None and (value < lo or (m["lo_open"] and value == lo)) or \
               hi is not None and (value > hi or (m["hi_open"] and value == hi)):
                raise ConfigError(f"{name} = {value!r} is outside the allowed range {_range_text(m)}")
        self.validate()

    def validate(self) -> None:
        """Cross-field checks; subclasses override and raise ``ConfigError``."""

    @classmethod
    def check_given(cls, name: str, value: Any) -> None:
        """Refuse a value that is valid as a field but not as something a user gives (``--env-set``, a formation
        argument): e.g. an explicitly empty ``FormationConfig.offsets``, which would silently mean "the named
        formation". Subclasses override and raise ``ConfigError``; saved configs (``from_dict``) are not checked."""

    def replace(self, **changes: Any) -> "Config":
        """A validated copy with some fields changed; unknown names raise ``ConfigError``."""
        names = {f.name for f in dataclasses.fields(self)}
        unknown = set(changes) - names
        if unknown:
            raise ConfigError(f"{type(self).__name__} has no field(s) {sorted(unknown)}; known: {sorted(names)}")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "Config":
        """Build from a (possibly nested) dict, rejecting unknown keys at every level."""
        hints = typing.get_type_hints(cls)
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ConfigError(f"{cls.__name__} has no field(s) {sorted(unknown)}; known: {sorted(names)}")
        kwargs = {}
        for key, value in data.items():
            hint = hints[key]
            if isinstance(hint, type) and issubclass(hint, Config) and isinstance(value, dict):
                value = hint.from_dict(value)
            elif isinstance(value, list):
                value = tuple(tuple(v) if isinstance(v, list) else v for v in value)
            kwargs[key] = value
        return cls(**kwargs)


class LoopConfig(Config):
    """Checks shared by the training-loop configs (which declare ``num_envs``, ``frames_per_batch``
    and the budgets ``max_frames``, ``max_episodes``, ``max_minutes``)."""

    def validate(self) -> None:
        name = type(self).__name__
        if self.frames_per_batch % self.num_envs:
            raise ConfigError(f"{name}.frames_per_batch = {self.frames_per_batch} must be a multiple "
                              f"of num_envs = {self.num_envs}")
        if self.max_frames == 0 and self.max_episodes == 0 and self.max_minutes == 0:
            raise ConfigError(f"{name}: set at least one of max_frames, max_episodes, max_minutes")
        batch, buffer = getattr(self, "batch_size", None), getattr(self, "buffer_size", None)
        if batch is not None and buffer is not None and batch > buffer:
            raise ConfigError(f"{name}.batch_size = {batch} must be <= {name}.buffer_size = {buffer} (every "
                              "minibatch is drawn from the replay buffer)")


def parse_overrides(pairs: list[str]) -> dict[str, Any]:
    """``["a=1", "b.c=paper", "d=[1, 2]"]`` -> ``{"a": 1, "b.c": "paper", "d": [1, 2]}`` (JSON values, else strings);
    a key given twice is an error (it would keep the last without a word)."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep or not key:
            raise ConfigError(f"override {pair!r} must look like FIELD=VALUE")
        if key in out:
            raise ConfigError(f"override {key!r} is given twice ({key}={json.dumps(out[key])} and {pair}); give it once")
        try:
            out[key] = json.loads(raw)
        except json.JSONDecodeError:
            out[key] = raw
    return out


def with_overrides(cfg: Config, overrides: dict[str, Any], _prefix: str = "") -> Config:
    """Apply dotted overrides to a nested config: ``{"control.ff_signs": "paper", "world.dt": 0.05}``.

    Every level is rebuilt once with all its overrides and validated then, so settings that are only valid together
    (``control.preview_horizon=10 leader_deterministic=true``) may come in any order; an unknown name raises
    ``ConfigError`` naming the whole dotted key the user gave; a value the user may not give
    (:meth:`Config.check_given`) too.
    """
    nested: dict[str, dict[str, Any]] = {}
    flat: dict[str, Any] = {}
    for dotted, value in overrides.items():
        head, _, rest = dotted.partition(".")
        if rest:
            if not isinstance(getattr(cfg, head, None), Config):
                raise ConfigError(f"{type(cfg).__name__} has no nested config {head!r} (in override "
                                  f"{_prefix + dotted!r})")
            nested.setdefault(head, {})[rest] = value
        else:
            type(cfg).check_given(head, value)
            flat[head] = value
    if both := sorted(set(nested) & set(flat)):
        raise ConfigError(f"override {_prefix + both[0]!r} is given whole and by its fields: give one of them")
    changes = {head: with_overrides(getattr(cfg, head), rest, f"{_prefix}{head}.") for head, rest in nested.items()}
    return cfg.replace(**changes, **flat) if changes or flat else cfg


def describe(cfg_cls: type[Config]) -> list[tuple[str, Any, str, str]]:
    """Rows ``(field, default, allowed range, doc)`` for documentation and ``--help`` texts."""
    rows = []
    for f in dataclasses.fields(cfg_cls):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        m = f.metadata
        allowed = str(m["choices"]) if m and m.get("choices") else (_range_text(m) if m and (m.get("lo") is not None or m.get("hi") is not None) else "")
        rows.append((f.name, default, allowed, m.get("doc", "") if m else ""))
    return rows
