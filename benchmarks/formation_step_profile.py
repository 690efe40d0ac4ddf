"""Where one collector step of the transformed ``FormationEnv`` spends its time, part by part.

    python benchmarks/formation_step_profile.py --json runs/bench/step_profile.json
    python benchmarks/formation_step_profile.py --B 4096 --reset-rows 20 --leader mlp

Times (ms per call, median of ``--repeats`` windows, 1 thread by default) at batch ``--B`` with the
scripted or the MLP leader: the base env's ``_step`` (eager and, with ``--compile``, compiled),
the leader policy alone, the transformed ``env.step``, and a partial reset of ``--reset-rows`` worlds:
the base env's ``_reset``, TorchRL's ``TensorDict.where`` merge and our row merge
(``hhypidrl.envs._reset_merge``) of the same tensors, and the whole ``env.maybe_reset``. A full
collector step, ``step_and_maybe_reset`` with that many worlds ending, is timed last.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import time
from pathlib import Path

import torch
from torchrl.envs.utils import _update_during_reset

from hhypidrl import cli
from hhypidrl.agents.leader import load_leader_policy
from hhypidrl.agents.scripted import PursuitLeader
from hhypidrl.envs import make_formation_env
from hhypidrl.envs._reset_merge import merge_reset_rows, partial_reset_rows
from hhypidrl.follower_eval import ZeroResidual


def timed(fn, calls: int, repeats: int) -> float:
    """Median ms per call of ``fn`` over ``repeats`` windows of ``calls`` calls, after a warm-up."""
    for _ in range(3):
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        out.append((time.perf_counter() - t0) / calls * 1e3)
    return sorted(out)[len(out) // 2]


def with_reset_mask(env, td, rows: int):
    """``td`` (a post-``step_mdp`` tensordict) with the first ``rows`` worlds marked done."""
    B, n = env.batch_size[0], env.base_env.n_followers
    mask = torch.zeros(B, 1, dtype=torch.bool)
    mask[:rows] = True
    td = td.clone(False)
    td.set("done", mask)
    td.set(("followers", "done"), mask.unsqueeze(-1).expand(B, n, 1).clone())
    return td, mask


def profile(B: int, rows: int, leader: str, calls: int, repeats: int, compile_step: bool) -> dict:
    lead = PursuitLeader() if leader == "none" else load_leader_policy()
    env = make_formation_env(num_envs=B, leader_policy=lead)
    base = env.base_env
    policy = ZeroResidual(env.full_action_spec["followers", "action"].shape)
    out: dict = {}
    with torch.no_grad():
        td = env.reset()
        for _ in range(5):
            _, td = env.step_and_maybe_reset(policy(td))
        td = policy(td)
        base_td = td.select(*base.full_observation_spec.keys(True, True), ("followers", "action"), strict=False)
        out["base_step_ms"] = timed(lambda: base._step(base_td), calls, repeats)
        out["leader_policy_ms"] = timed(lambda: base.leader_action(base_td.get("leader_observation")), calls, repeats)
        out["env_step_ms"] = timed(lambda: env.step(td.clone(False)), calls, repeats)
        nxt = env._step_mdp(env.step(td.clone(False)))
        marked, mask = with_reset_mask(env, nxt, rows)
        reset_in = marked.clone(False)
        reset_in.set("_reset", mask)
        reset_in.set(("followers", "_reset"), marked.get(("followers", "done")).clone())
        fresh = base._reset(reset_in.select(*env.reset_keys))
        out["base_reset_ms"] = timed(lambda: base._reset(reset_in.select(*env.reset_keys)), calls, repeats)
        out["torchrl_where_merge_ms"] = timed(
            lambda: _update_during_reset(fresh, reset_in.clone(False), env.reset_keys), calls, repeats)
        out["row_merge_ms"] = timed(lambda: (lambda t: merge_reset_rows(
            t, fresh, partial_reset_rows(t, env.reset_keys), env.reset_keys))(reset_in.clone(False)), calls, repeats)
        out["maybe_reset_ms"] = timed(lambda: env.maybe_reset(marked.clone(False)), calls, repeats)
        done_td = td.clone(False)
        out["step_and_maybe_reset_ms"] = timed(lambda: env.step_and_maybe_reset(done_td.clone(False)), calls, repeats)
        if compile_step:
            cenv = make_formation_env(num_envs=B, leader_policy=lead, compile_step=True)
            t0 = time.perf_counter()
            cenv.base_env._step(base_td)
            out["compile_s"] = time.perf_counter() - t0
            out["base_step_compiled_ms"] = timed(lambda: cenv.base_env._step(base_td), calls, repeats)
    return out


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--B", type=int, default=4096)
    p.add_argument("--reset-rows", type=int, default=20, help="worlds that end in the profiled reset")
    p.add_argument("--leader", choices=["none", "mlp"], default="none")
    p.add_argument("--calls", type=int, default=30)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--no-compile", action="store_true", help="skip the compiled-step row")
    p.add_argument("--json", type=cli.json_file, default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    res = profile(args.B, args.reset_rows, args.leader, args.calls, args.repeats, not args.no_compile)
    meta = {"B": args.B, "reset_rows": args.reset_rows, "leader_policy": args.leader, "threads": args.threads,
            "date": datetime.datetime.now().isoformat(timespec="seconds"), "loadavg": os.getloadavg()[0],
            "machine": f"{platform.machine()} {os.cpu_count()} cores", "torch": torch.__version__}
    print(f"FormationEnv + transforms, B = {args.B}, leader {args.leader}, {args.reset_rows} worlds reset, "
          f"{args.threads} thread(s), load {meta['loadavg']:.2f}")
    for k, v in res.items():
        print(f"  {k:28s} {v:9.3f}")
    report = {**meta, **res}
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
