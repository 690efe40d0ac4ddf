"""What every recipe shares on the command line: checked argument types, one-line errors, resume checks."""
from __future__ import annotations

import argparse
import json
import signal
import sys
import tempfile
import threading
from pathlib import Path
from typing import Callable

from .checkpoints import CheckpointError
from .config import ConfigError

SEED_MAX = 2 ** 32 - 1


def _number_in(cast, what: str, lo, hi, lo_open: bool = False) -> Callable[[str], float]:
    """An argparse ``type``: a ``cast`` value in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``; argparse names the
    flag in its error)."""
    span = f"{'(' if lo_open else '['}{lo}, {hi}]"

    def parse(text: str):
        try:
            value = cast(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {what} in {span}, got {text!r}") from None
        if not (lo < value if lo_open else lo <= value) or not value <= hi:   # also refuses nan and inf for floats
            shown = value if cast is int else text
            raise argparse.ArgumentTypeError(f"must be {'in' if cast is int else 'a finite number in'} "
                                             f"{span}, got {shown}")
        return value
    parse.__name__ = "integer" if cast is int else "number"
    return parse


def int_in(lo: int, hi: int) -> Callable[[str], int]:
    """An argparse ``type``: an integer in ``[lo, hi]``."""
    return _number_in(int, "an integer", lo, hi)


def float_in(lo: float, hi: float, lo_open: bool = False) -> Callable[[str], float]:
    """An argparse ``type``: a finite number in ``[lo, hi]``, or ``(lo, hi]`` with ``lo_open``."""
    return _number_in(float, "a number", lo, hi, lo_open)


def device_type(text: str) -> str:
    """An argparse ``type``: a torch device this machine has (``cpu``, ``cuda``, ``cuda:N``, ``mps``), checked
    before any work so that a missing GPU is one line, not a traceback from deep inside torch."""
    import torch
    try:
        device = torch.device(text)
    except (RuntimeError, ValueError):
        raise argparse.ArgumentTypeError(f"{text!r} is not a torch device (use cpu, cuda, cuda:N or mps)") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise argparse.ArgumentTypeError(f"{text!r}: this machine has no usable CUDA GPU "
                                             "(torch.cuda.is_available() is False); use cpu")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise argparse.ArgumentTypeError(f"{text!r}: this machine has {torch.cuda.device_count()} CUDA "
                                             "device(s)")
    elif device.type == "mps":
        if not torch.backends.mps.is_available():
            raise argparse.ArgumentTypeError(f"{text!r}: this machine has no MPS device; use cpu")
    elif device.type != "cpu":
        raise argparse.ArgumentTypeError(f"{text!r}: only cpu, cuda and mps devices are supported")
    return text


def _writable_place(path: Path) -> str | None:
    """Why ``path`` (a file or folder to be created or replaced) cannot be written, or ``None``: the nearest
    existing ancestor must be a folder this process may write into."""
    parent = path.parent if path.parent != Path("") else Path(".")
    while not parent.exists() and not parent.is_symlink():
        if parent == parent.parent:
            break
        parent = parent.parent
    if not parent.is_dir():
        return f"{parent} is not a folder"
    return _probe_write(parent)


def _probe_write(folder: Path) -> str | None:
    """Why nothing can be created in ``folder``, or ``None``: a real probe (a temporary file made and removed),
    since permission bits do not tell for root, read-only mounts or ``/proc``."""
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".hhypidrl-probe-"):
            pass
    except OSError as err:
        return f"cannot write into {folder} ({err.strerror or err})"
    return None


def output_file(*suffixes: str) -> Callable[[str], Path]:
    """An argparse ``type`` for a file a recipe writes (``--json``, ``--figure``): checked before any work. It
    must end in one of ``suffixes``; an existing path must be a regular file (a directory, a symlink or a
    device node is refused, never replaced or followed); its folder must be writable (created if missing)."""
    shown = " or ".join(suffixes)

    def parse(text: str) -> Path:
        if not text.strip():
            raise argparse.ArgumentTypeError("is empty; give a file name")
        path = Path(text)
        if path.suffix.lower() not in suffixes:
            raise argparse.ArgumentTypeError(f"{text!r} must end in {shown}")
        if path.is_symlink():
            raise argparse.ArgumentTypeError(f"{text!r} is a symlink; give the file's real path")
        if path.exists() and not path.is_file():
            raise argparse.ArgumentTypeError(f"{text!r} exists and is not a regular file")
        why = _writable_place(path)
        if why:
            raise argparse.ArgumentTypeError(f"{text!r}: {why}")
        return path
    parse.__name__ = "file"
    return parse


def output_dir(text: str) -> Path:
    """An argparse ``type`` for a folder a recipe writes into (``--out``, ``--run-dir``): checked before any
    work. Not empty (``""`` would write into the current folder); an existing path must be a folder (a symlink
    to one is followed: that is where the user keeps runs); otherwise its nearest existing ancestor must be a
    writable folder."""
    if not text.strip():
        raise argparse.ArgumentTypeError("is empty; give a folder")
    path = Path(text)
    if path.exists():
        if not path.is_dir():
            raise argparse.ArgumentTypeError(f"{text!r} exists and is not a folder")
        why = _probe_write(path)
        if why:
            raise argparse.ArgumentTypeError(f"{text!r}: {why}")
        return path
    why = _writable_place(path)
    if why:
        raise argparse.ArgumentTypeError(f"{text!r}: {why}")
    return path


output_dir.__name__ = "folder"


def input_path(text: str) -> Path:
    """An argparse ``type`` for a file a recipe reads (``--checkpoint``, ``--followers``): not empty (``""`` is
    the current folder, which would be refused later without naming the flag). Whether it exists and what it holds
    is checked by its loader, which names the file."""
    if not text.strip():
        raise argparse.ArgumentTypeError("is empty; give a file")
    return Path(text)


input_path.__name__ = "file"


def followers_file(text: str) -> Path | str:
    """An argparse ``type`` for a follower residual: a policy file, or ``general`` (kept as
    :data:`hhypidrl.agents.general.GENERAL`) for the shipped formation-general one (one residual for any formation,
    issue 21), which the recipe resolves for its disturbance (:func:`hhypidrl.agents.general.resolve_general`)."""
    if text == "general":
        from .agents.general import GENERAL
        return GENERAL
    return input_path(text)


followers_file.__name__ = "file or 'general'"
json_file = output_file(".json")
figure_file = output_file(".png", ".pdf", ".svg")
seed_type = int_in(0, SEED_MAX)
episodes_type = int_in(1, 1_000_000)
threads_type = int_in(1, 256)
preview_type = int_in(1, 50)


def formation_type(text: str):
    """``--formation``: a name, a JSON object of ``FormationConfig`` fields, or a JSON file holding one
    (``FormationConfig.from_arg``), checked at parse time: a bad value is one argparse line."""
    from .config import FormationConfig
    try:
        return FormationConfig.from_arg(text)
    except (ConfigError, OSError, UnicodeDecodeError) as err:
        raise argparse.ArgumentTypeError(str(err).splitlines()[0]) from None


def config_json(cls) -> Callable[[str], object]:
    """An argparse ``type``: a JSON object of ``cls``'s fields (a :class:`~hhypidrl.config.Config`), validated at
    parse time; a bad value is one argparse line naming the field."""
    def parse(text: str):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise argparse.ArgumentTypeError(f"must be a JSON object of {cls.__name__} fields: {err}") from None
        if not isinstance(data, dict):
            raise argparse.ArgumentTypeError(f"must be a JSON object of {cls.__name__} fields, got {text!r}")
        try:
            return cls.from_dict(data)
        except ConfigError as err:
            raise argparse.ArgumentTypeError(str(err).splitlines()[0]) from None

    parse.__name__ = cls.__name__
    return parse


follower_accel_type = float_in(0.0, 1000.0, lo_open=True)
FOLLOWER_ACCEL_HELP = ("the followers' acceleration limit a_f [m/s^2] (SPEC §13; default: none, the paper's instant "
                       "velocity); with --leader formation-aware it picks the leader (and residual) shipped for it")


def add_accel_leader_flags(p: argparse.ArgumentParser, checkpoint_help: str) -> None:
    """The flags of the recipes that study a learned leader under a follower acceleration limit on a grid of moves
    (``leader_relaxation.py``, ``min_time_leader.py``): the formation, the limit, the leader file, the test episodes
    and the grid's moves per step."""
    p.add_argument("--formation", required=True,
                   help="the named formation whose slots limit the leader (triangle, line, ...)")
    p.add_argument("--follower-accel", type=follower_accel_type, required=True, metavar="A_F",
                   help="the followers' acceleration limit [m/s^2]")
    p.add_argument("--checkpoint", type=input_path, default=None, help=checkpoint_help)
    p.add_argument("--episodes", type=episodes_type, default=1000)
    p.add_argument("--seed", type=seed_type, default=0)
    p.add_argument("--speed-steps", type=int_in(1, 16), default=4, help="speed moves per a_max dt (default 4)")
    p.add_argument("--steer-steps", type=int_in(1, 16), default=4, help="steering moves per steer-rate dt (default 4)")
    from .leader_relaxation import GRIDS
    p.add_argument("--grid", choices=GRIDS, default="uniform",
                   help="the (speed, steering) grid: uniform, or finer near straight ahead, where a fast leader "
                        "steers, with speed steps that reach the limit's straight-line change "
                        "(hhypidrl.leader_relaxation.move_grid; default uniform)")


def add_accel_margin_flags(p: argparse.ArgumentParser) -> None:
    """``--kappa-accel`` and ``--hold-share``: the design margins of the leader's acceleration limit
    (``FeasibilityConfig.kappa_accel``, ``accel_hold_share``) in place of those the leader was trained with, for a
    leader that plans (the min-time leader) rather than one that learned them; :func:`with_accel_margins` applies
    them."""
    from .config import FeasibilityConfig
    d = FeasibilityConfig()
    p.add_argument("--kappa-accel", type=float_in(0.0, 1.0, lo_open=True), default=None, metavar="K",
                   help=f"the share of a_f a slot may ask (default: the leader's own, {d.kappa_accel} for the "
                        "shipped ones)")
    p.add_argument("--hold-share", type=float_in(0.0, 1.0, lo_open=True), default=None, metavar="ETA",
                   help=f"the share of that a steady turn may use (default: the leader's own, {d.accel_hold_share})")


def with_accel_margins(args, feasibility):
    """``feasibility`` with the margins of :func:`add_accel_margin_flags` that were given; a
    :class:`~hhypidrl.config.ConfigError` where it has no acceleration limit for them to set."""
    from .config import ConfigError
    fields = {"--kappa-accel": "kappa_accel", "--hold-share": "accel_hold_share"}
    given = {field: v for flag, field in fields.items() if (v := getattr(args, flag[2:].replace("-", "_"))) is not None}
    if given and not feasibility.accel_enabled:
        flag = next(flag for flag, field in fields.items() if field in given)
        raise ConfigError(f"{flag} sets a margin of the leader's acceleration limit: give --follower-accel with a "
                          "leader under one")
    return feasibility.replace(**given) if given else feasibility


def add_wall_shield_flags(p: argparse.ArgumentParser) -> None:
    """``--walls [MARGIN]``: the min-time leader's wall shield (:class:`~hhypidrl.config.WallShieldConfig`), off
    unless given; :func:`wall_shield` builds it."""
    from .config import WallShieldConfig
    d = WallShieldConfig()
    p.add_argument("--walls", type=float_in(0.0, 2.0), nargs="?", const=d.margin, default=None, metavar="MARGIN",
                   help="the min-time leader takes only moves after which a backup (settle into a circle its "
                        f"followers' limit lets it hold) keeps it MARGIN m inside the world (default {d.margin}; off "
                        "unless given; hhypidrl.wall_shield)")


def wall_shield(args, table_flag: str | None = None):
    """The :class:`~hhypidrl.config.WallShieldConfig` of :func:`add_wall_shield_flags`, or ``None``; with
    ``table_flag`` (the recipe's table option, e.g. ``"--leader-table"``) a
    :class:`~hhypidrl.config.ConfigError` where ``--walls`` is given without it: only a min-time leader is
    shielded."""
    from .config import WallShieldConfig
    if args.walls is None:
        return None
    _needs_table(args, table_flag, "walls")
    return WallShieldConfig(margin=args.walls)


#: what each min-time leader option does, for the one line that refuses it without a table
TABLE_OPTIONS = {"walls": "--walls shields", "beam": "--beam plans for"}


def needs_table(option: str, table, table_flag: str) -> None:
    """A :class:`~hhypidrl.config.ConfigError` where the min-time leader's ``option`` (a key of
    :data:`TABLE_OPTIONS`) is given without a table (``table`` is ``None``; ``table_flag`` names the recipe's
    option for it, e.g. ``"--leader-table"``)."""
    from .config import ConfigError
    if table is None:
        raise ConfigError(f"{TABLE_OPTIONS[option]} the min-time leader: give {table_flag}")


def _needs_table(args, table_flag: str | None, option: str) -> None:
    """:func:`needs_table` on the recipe's table option ``table_flag`` (``None``: the recipe always has one)."""
    if table_flag is not None:
        needs_table(option, getattr(args, table_flag[2:].replace("-", "_")), table_flag)


def add_beam_plan_flags(p: argparse.ArgumentParser) -> None:
    """``--beam [WIDTH]``: the min-time leader's whole-episode plan (:class:`~hhypidrl.config.BeamPlanConfig`),
    off unless given; :func:`beam_plan` builds it."""
    from .config import BeamPlanConfig
    d = BeamPlanConfig()
    p.add_argument("--beam", type=int_in(1, 100_000), nargs="?", const=d.width, default=None, metavar="WIDTH",
                   help="the min-time leader plans each episode by a beam search of WIDTH nodes a step over its "
                        f"move grid (default {d.width}; off unless given) and drives the plan where it is shorter "
                        "than its own policy (hhypidrl.min_time_plan)")


def beam_plan(args, table_flag: str | None = None, replan: bool = False):
    """The :class:`~hhypidrl.config.BeamPlanConfig` of :func:`add_beam_plan_flags`, or ``None``; a
    :class:`~hhypidrl.config.ConfigError` where ``--beam`` is given with the recipe's edge escape (``--escape`` or
    ``--leader-escape``, which would override the plans) or, with ``table_flag``, without that table option. The
    recipes count each row's first episode only, so by default they plan only those (``replan``)."""
    from .config import BeamPlanConfig, ConfigError
    if args.beam is None:
        return None
    for flag in ("--escape", "--leader-escape"):
        if getattr(args, flag[2:].replace("-", "_"), None):
            raise ConfigError(f"--beam drives whole-episode plans, which the edge escape would override: give one "
                              f"of --beam, {flag}")
    _needs_table(args, table_flag, "beam")
    return BeamPlanConfig(width=args.beam, replan=replan)


def add_episode_flags(p: argparse.ArgumentParser) -> None:
    """``--episodes`` (200), ``--seed`` (0), ``--threads`` (1), ``--device`` (cpu): the test episodes of an
    evaluation recipe and where it runs."""
    p.add_argument("--episodes", type=episodes_type, default=200)
    p.add_argument("--seed", type=seed_type, default=0)
    p.add_argument("--threads", type=threads_type, default=1)
    p.add_argument("--device", type=device_type, default="cpu")


def add_link_flags(p: argparse.ArgumentParser) -> None:
    """``--estimator``, ``--observer`` and ``--leader-plan`` (issue 20, docs/link.md): the link stack of every follower
    recipe. Defaults are ``None`` so that a recipe can tell "not given" (e.g. on ``--resume``); :func:`link_fields`
    turns them into ``ControlConfig`` fields."""
    p.add_argument("--estimator", choices=("none", "predict", "kalman"), default=None,
                   help="leader state over a delayed, noisy link (control.leader_estimator; acts with leader sensing "
                        "disturbances): as received, rolled ahead over the delay with the broadcast commands, or "
                        "filtered by an EKF first; default none")
    p.add_argument("--observer", choices=("off", "on"), default=None,
                   help="the followers' disturbance observer: own gain error and drift estimated, the preset's "
                        "actuator lag known, all inverted (control.disturbance_observer); default off")
    p.add_argument("--leader-plan", action="store_true",
                   help="the leader broadcasts its next k commands (k = the leader delay; control.leader_plan): the "
                        "estimator and the intent feed-forward use them")


def add_gain_flags(p: argparse.ArgumentParser) -> None:
    """``--gains {paper,deadbeat}``: the named PD gains of the follower law (``control.GAINS``, docs/gains.md);
    default ``None`` = not given (the paper's, or a residual's own)."""
    p.add_argument("--gains", choices=("paper", "deadbeat"), default=None,
                   help="the feedback gains: the paper's K_p = 5, K_d = 1.5 (default), or deadbeat K_p = 1/dt, K_d = 0 "
                        "(lands on the slot in one step where the speed limit allows; docs/gains.md)")


def gain_fields(args, dt: float) -> dict:
    """The ``ControlConfig`` fields ``kp``, ``kd`` of ``--gains`` (empty when it is not given)."""
    from .control import gain_fields as named
    return {} if args.gains is None else named(args.gains, dt)


def link_fields(args, disturbance) -> dict:
    """The ``ControlConfig`` fields of :func:`add_link_flags`' flags; the observer knows the lag of ``disturbance``
    (a ``DisturbanceConfig``)."""
    observer = args.observer == "on"
    return dict(leader_estimator=args.estimator or "none", leader_plan=args.leader_plan,
                disturbance_observer=observer, observer_lag_tau=disturbance.lag_tau if observer else 0.0)


def resume_conflicts(run_dir: Path, given: dict, budget_fields: tuple = ()) -> list[str]:
    """Differences between explicitly given settings and a run folder's saved ``config.json``.

    ``given`` maps ``"seed"``, ``"train"`` (a config dict), ``"env"`` (a config dict) to the values the
    command line asks for; ``budget_fields`` of ``train`` may change on resume and are not compared.
    """
    path = Path(run_dir) / "config.json"
    if not path.exists():
        return []
    saved = json.loads(path.read_text())
    out = []
    if "seed" in given and given["seed"] != saved["seed"]:
        out.append(f"--seed {given['seed']} (the run has seed {saved['seed']})")
    for part in ("train", "env"):
        if part in given:
            diff = _diff(saved[part], given[part], skip=budget_fields if part == "train" else ())
            out += [f"{part} {k} = {b!r} (the run has {a!r})" for k, a, b in diff]
    return out


def refuse_resume_conflicts(run_dir: Path, given: dict, budget_fields: tuple = ()) -> None:
    """Stop with one line naming every setting that differs from the run being resumed."""
    conflicts = resume_conflicts(run_dir, given, budget_fields)
    if conflicts:
        raise SystemExit(f"error: --resume continues {run_dir} with its saved config; these differ: "
                         + "; ".join(conflicts))


def warn_if_wall_capped(result: dict, max_minutes: float, run_dir: Path) -> None:
    """Say so when the wall-time safety cap, not the frame budget, ended a training."""
    if result["stopped_by"] == "max_minutes":
        print(f"WARNING: the {max_minutes:g}-minute wall-time safety cap stopped training at {result['frames']} "
              "frames, so this result depends on the machine's speed and load; resume with a larger cap "
              f"(--run-dir {run_dir} --resume --set max_minutes=...) to finish the frame budget")


def _diff(a: dict, b: dict, prefix: str = "", skip: tuple = ()) -> list[tuple]:
    rows = []
    for k in sorted(set(a) | set(b)):
        if k in skip:
            continue
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            rows += _diff(va, vb, f"{prefix}{k}.")
        elif json.dumps(va) != json.dumps(vb):
            rows.append((prefix + k, va, vb))
    return rows


#: the exit codes of every recipe run through :func:`run` (README, "Exit codes")
EXIT_OK, EXIT_TARGET_MISSED, EXIT_BAD_INPUT = 0, 1, 2


def run(main: Callable, argv=None) -> None:
    """Run a recipe's ``main`` and map how it ended to the exit code:

    - 0: done; 1: a result with ``"target_met": False`` (the recipe said what was missed);
    - 2: the errors a user can cause (bad input, a refused checkpoint or ``--resume``, a busy run folder, a
      diverged run), each one ``error: ...`` line; argparse's own usage errors exit 2 too;
    - 130 / 143 (``128 + signal``): SIGINT (Ctrl-C) or SIGTERM, one line (a training run says at which frame,
      which checkpoint generation it can resume from, and that ``--resume`` does it), no traceback.
    """
    from .training.base import Interrupted, RunFolderBusy, TrainingDiverged
    previous = _sigterm_as_interrupt(Interrupted)
    try:
        result = main(argv)
    except (ConfigError, CheckpointError, RunFolderBusy, TrainingDiverged, FileExistsError) as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(EXIT_BAD_INPUT)
    except KeyboardInterrupt as err:
        signum = getattr(err, "signum", signal.SIGINT)
        print(str(err) or f"interrupted ({signal.Signals(signum).name})", file=sys.stderr)
        sys.exit(128 + signum)
    except SystemExit as err:
        if isinstance(err.code, str):            # a recipe's own "error: ..." line (e.g. a refused --resume)
            print(err.code, file=sys.stderr)
            sys.exit(EXIT_BAD_INPUT)
        raise
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    if isinstance(result, dict) and result.get("target_met") is False:
        sys.exit(EXIT_TARGET_MISSED)


def _sigterm_as_interrupt(interrupted: type):
    """Make SIGTERM raise ``interrupted(SIGTERM)`` like Ctrl-C raises ``KeyboardInterrupt`` (main thread, unless
    it is ignored or already handled in Python); returns the handler to put back, or None."""
    if threading.current_thread() is not threading.main_thread():
        return None
    previous = signal.getsignal(signal.SIGTERM)
    if previous is not signal.SIG_DFL:
        return None

    def handler(signum, frame):
        raise interrupted(signum)
    signal.signal(signal.SIGTERM, handler)
    return previous
