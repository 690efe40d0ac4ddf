"""Environment throughput: env-steps/s (one world advanced by one step) of the batched environments.

    python benchmarks/env_throughput.py --json runs/bench/env_throughput.json
    python benchmarks/env_throughput.py --sizes 1 64 1024 4096 --device cuda
    python benchmarks/env_throughput.py --only formation --sizes 4096 --seconds 2

Rows: ``leader`` (``AckermannNavEnv``, constant action) and ``formation`` (``FormationEnv``, N = 3,
zero residual; ``leader_policy`` ``none`` = the scripted :class:`PursuitLeader`, ``mlp`` = the
shipped trained leader), each raw and with the full transform stack (``make_leader_env`` /
``make_formation_env``); plus ``numpy_baseline``: the same formation dynamics one world at a time
through the plain numpy ``gymnasium.Env`` of ``benchmarks/numpy_formation_env.py``, and the ratio
to it. A step is ``policy`` + ``env.step_and_maybe_reset`` (what a collector does per step, partial
resets included, no trajectory stacking), median of ``--repeats`` timed windows after a warm-up.
For B in ``--compile-sizes`` the transformed formation env is also timed with ``compile_step=True``
(``compiled`` column; its compile time in ``compile_s``). ``--preview H ...`` adds transformed formation rows with
the preview follower law (``control.preview_horizon = H``, followers at ``a_f = 2``; ``preview`` column):

    python benchmarks/env_throughput.py --only formation --sizes 16 200 --preview 5 10 --compile-sizes
Every row records ``os.getloadavg()``: on a shared machine, compare ratios from one run.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch
from tensordict.nn import TensorDictModule

from hhypidrl import cli
from hhypidrl.agents.leader import load_leader_policy
from hhypidrl.agents.scripted import PursuitLeader
from hhypidrl.config import ControlConfig, FollowerConfig, FormationEnvConfig
from hhypidrl.envs import AckermannNavEnv, FormationEnv, make_formation_env, make_leader_env
from hhypidrl.follower_eval import ZeroResidual

try:
    from numpy_formation_env import NumpyFormationEnv
except ImportError:
    from benchmarks.numpy_formation_env import NumpyFormationEnv


class ConstantAction(torch.nn.Module):
    """Full throttle, gentle left turn: keeps worlds moving, reaching and leaving."""

    def forward(self, obs):
        return torch.tensor([1.0, 0.3], device=obs.device).expand(*obs.shape[:-1], 2)


def _sync(device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def time_steps(env, policy, steps: int, repeats: int) -> float:
    """Median env-steps/s over ``repeats`` windows of ``steps`` collector-style steps."""
    rates = []
    with torch.no_grad():
        td = env.reset()
        for _ in range(5):
            _, td = env.step_and_maybe_reset(policy(td))
        for _ in range(repeats):
            _sync(env.device)
            t0 = time.perf_counter()
            for _ in range(steps):
                _, td = env.step_and_maybe_reset(policy(td))
            _sync(env.device)
            rates.append(env.batch_size.numel() * steps / (time.perf_counter() - t0))
    return float(np.median(rates))


def time_numpy(steps: int, repeats: int) -> float:
    """Median env-steps/s of the one-world numpy env with a zero residual (reset on done)."""
    env = NumpyFormationEnv()
    env.reset(seed=0)
    action = np.zeros(env.action_space.shape, np.float32)
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            _, _, term, trunc, _ = env.step(action)
            if term or trunc:
                env.reset()
        rates.append(steps / (time.perf_counter() - t0))
    return float(np.median(rates))


def _steps_for(B: int, seconds: float, per_step_s: float) -> int:
    return max(5, int(seconds / max(per_step_s, 1e-5)))


def _calibrated(env, policy, seconds: float, repeats: int) -> float:
    """Pick the window length from a short probe so each window lasts about ``seconds / repeats``."""
    probe = time_steps(env, policy, 5, 1)
    per_step = env.batch_size.numel() / probe
    return time_steps(env, policy, _steps_for(env.batch_size.numel(), seconds / repeats, per_step), repeats)


def leader_rows(sizes, device, seconds, repeats) -> list[dict]:
    policy = TensorDictModule(ConstantAction(), in_keys=["observation"], out_keys=["action"])
    rows = []
    for B in sizes:
        for transforms in (False, True):
            env = (make_leader_env(num_envs=B, device=device) if transforms
                   else AckermannNavEnv(batch_size=[B], device=device))
            rows.append({"env": "leader", "B": B, "transforms": transforms, "leader_policy": "none",
                         "env_steps_per_s": _calibrated(env, policy, seconds, repeats)})
    return rows


def formation_rows(sizes, device, seconds, repeats, leader_policies=("none", "mlp"),
                   compile_sizes=()) -> list[dict]:
    """Raw and transformed, each leader policy; with ``compile_step=True`` too for B in ``compile_sizes``
    (transformed only; the compile time is reported, not timed into the rate)."""
    rows = []
    for B in sizes:
        for lp in leader_policies:
            for transforms, compiled in ((False, False), (True, False)) + (((True, True),) if B in compile_sizes else ()):
                leader = PursuitLeader() if lp == "none" else load_leader_policy(device=device)
                env = (make_formation_env(num_envs=B, device=device, leader_policy=leader, compile_step=compiled)
                       if transforms else FormationEnv(batch_size=[B], device=device, leader_policy=leader))
                policy = ZeroResidual(env.full_action_spec["followers", "action"].shape)
                t0 = time.perf_counter()
                if compiled:
                    time_steps(env, policy, 1, 1)
                row = {"env": "formation", "B": B, "transforms": transforms, "leader_policy": lp,
                       "compiled": compiled, "compile_s": time.perf_counter() - t0 if compiled else 0.0}
                rows.append({**row, "env_steps_per_s": _calibrated(env, policy, seconds, repeats)})
    return rows


def preview_rows(sizes, device, seconds, repeats, horizons) -> list[dict]:
    """The transformed formation env behind the scripted leader with the preview law of each horizon
    (:mod:`hhypidrl.preview`; followers at ``a_f = 2``, the preview's defaults otherwise)."""
    rows = []
    for h in horizons:
        cfg = FormationEnvConfig(follower=FollowerConfig(max_accel=2.0), control=ControlConfig(preview_horizon=h))
        for B in sizes:
            env = make_formation_env(cfg, num_envs=B, device=device, leader_policy=PursuitLeader())
            policy = ZeroResidual(env.full_action_spec["followers", "action"].shape)
            rows.append({"env": "formation", "B": B, "transforms": True, "leader_policy": "none", "compiled": False,
                         "preview": h, "env_steps_per_s": _calibrated(env, policy, seconds, repeats)})
    return rows


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="+", default=[1, 64, 1024, 4096])
    p.add_argument("--seconds", type=float, default=1.5, help="timed seconds per row (split into repeats)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--device", nargs="+", default=["cpu"] + (["cuda"] if torch.cuda.is_available() else []))
    p.add_argument("--only", choices=["leader", "formation", "numpy"], nargs="+",
                   default=["leader", "formation", "numpy"])
    p.add_argument("--compile-sizes", type=int, nargs="*", default=[4096],
                   help="B values that also get a FormationEnv(compile_step=True) row")
    p.add_argument("--preview", type=cli.preview_type, nargs="*", default=[], metavar="H",
                   help="also time the formation env with the preview law of these horizons")
    p.add_argument("--json", type=cli.json_file, default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    meta = {"date": datetime.datetime.now().isoformat(timespec="seconds"), "threads": args.threads,
            "machine": f"{platform.machine()} {os.cpu_count()} cores", "torch": torch.__version__}
    rows: list[dict] = []
    for dev in map(torch.device, args.device):
        kinds = {"leader": leader_rows(args.sizes, dev, args.seconds, args.repeats) if "leader" in args.only else [],
                 "formation": formation_rows(args.sizes, dev, args.seconds, args.repeats,
                                             compile_sizes=args.compile_sizes) if "formation" in args.only else []}
        if "formation" in args.only:
            kinds["formation"] += preview_rows(args.sizes, dev, args.seconds, args.repeats, args.preview)
        for r in kinds["leader"] + kinds["formation"]:
            rows.append({**r, "device": str(dev), "loadavg": os.getloadavg()[0], **meta})
    if "numpy" in args.only:
        rate = time_numpy(_steps_for(1, args.seconds / args.repeats, 1e-4), args.repeats)
        rows.append({"env": "numpy_baseline", "B": 1, "transforms": True, "leader_policy": "none", "device": "cpu",
                     "env_steps_per_s": rate, "loadavg": os.getloadavg()[0], **meta})
        for r in rows:
            if r["env"] == "formation":
                r["ratio_to_numpy"] = r["env_steps_per_s"] / rate
    print(f"{'env':15s} {'device':6s} {'B':>6s} {'transforms':>10s} {'leader':>6s} {'compiled':>8s} {'preview':>7s} "
          f"{'env-steps/s':>14s} "
          f"{'x numpy':>8s} {'load':>5s}   ({meta['machine']}, {args.threads} thread(s), {meta['date']})")
    for r in rows:
        ratio = f"{r['ratio_to_numpy']:8.1f}" if "ratio_to_numpy" in r else " " * 8
        print(f"{r['env']:15s} {r['device']:6s} {r['B']:6d} {str(r['transforms']):>10s} {r['leader_policy']:>6s} "
              f"{str(r.get('compiled', '')):>8s} {r.get('preview', 0):7d} "
              f"{r['env_steps_per_s']:14,.0f} {ratio} {r['loadavg']:5.2f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=2))
    return rows


if __name__ == "__main__":
    main()
