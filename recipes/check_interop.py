"""Run the outside checkers on the front doors and print what they say (docs/interop.md).

    python recipes/check_interop.py

Gymnasium's ``check_env`` on ``hhypidrl/LeaderNav-v0`` and ``hhypidrl/Formation-v0`` (with
``render_mode="rgb_array"``), PettingZoo's ``parallel_api_test``, ``parallel_seed_test`` and (AEC form)
``api_test`` on ``hhypidrl.pettingzoo``; every warning they raise is printed. Needs the ``[pettingzoo]`` extra.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import time
import warnings

import gymnasium as gym
from gymnasium.utils.env_checker import check_env

from hhypidrl import cli
from hhypidrl.gym import FORMATION_ID, LEADER_NAV_ID


def run_check(name: str, fn) -> bool:
    """Run ``fn`` and print its name, outcome, wall time, printed output and warnings."""
    out = io.StringIO()
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught, contextlib.redirect_stdout(out):
        warnings.simplefilter("always")
        try:
            fn()
            ok, err = True, ""
        except Exception as e:  # noqa: BLE001  (the report names whatever failed)
            ok, err = False, f"{type(e).__name__}: {e}"
    print(f"{name}: {'passed' if ok else 'FAILED ' + err} ({time.perf_counter() - t0:.1f} s)")
    for line in out.getvalue().splitlines():
        print(f"    printed: {line}")
    for w in dict.fromkeys(str(w.message).replace("\x1b[33m", "").replace("\x1b[0m", "") for w in caught):
        print(f"    warning: {w}")
    return ok


def main(argv=None) -> bool:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cycles", type=cli.int_in(1, 10 ** 6), default=1000, help="PettingZoo test cycles")
    args = p.parse_args(argv)
    from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

    import hhypidrl.pettingzoo as hpz
    ok = [run_check(f"gymnasium check_env {env_id}", lambda env_id=env_id: check_env(
        gym.make(env_id, render_mode="rgb_array").unwrapped)) for env_id in (LEADER_NAV_ID, FORMATION_ID)]
    ok.append(run_check("pettingzoo parallel_api_test", lambda: parallel_api_test(hpz.parallel_env(),
                                                                                 num_cycles=args.cycles)))
    ok.append(run_check("pettingzoo parallel_seed_test", lambda: parallel_seed_test(hpz.parallel_env)))
    ok.append(run_check("pettingzoo api_test (AEC form)", lambda: api_test(hpz.env(), num_cycles=args.cycles)))
    return all(ok)


if __name__ == "__main__":
    raise SystemExit(0 if main() else 1)
