"""FF + PD (no learning) under the two hierarchy options of issue 12, in one table.

    python recipes/hierarchy_options.py --episodes 200 --seed 0 --out docs/results/hierarchy

For every leader x formation it evaluates FF + PD with the paper's feed-forward and with the leader-intent
feed-forward (``ControlConfig.ff_source``), each without and with the formation-feasibility limit on the
leader (``FeasibilityConfig``, for ``--kappa`` and each ``--gives-way``), and a sweep of ``kappa``
(``--sweep``). ``--spawn-radius 0`` spawns the followers on their slots, which takes the spawn transient out
of the errors. Writes ``hierarchy.json`` and ``hierarchy.md`` into ``--out``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

from hhypidrl import cli
from hhypidrl.agents.leader import LEADER_KINDS, make_leader_policy
from hhypidrl.config import ControlConfig, FeasibilityConfig, FollowerConfig, FormationConfig, FormationEnvConfig
from hhypidrl.envs import FormationEnv
from hhypidrl.follower_eval import controller_config, evaluate

FORMATIONS = FormationConfig.__dataclass_fields__["name"].metadata["choices"]
kappa_type = cli.float_in(0.0, 1.0, lo_open=True)             # FeasibilityConfig.kappa
spawn_radius_type = cli.float_in(0.0, 1e6)                     # FollowerConfig.spawn_radius

KEYS = ("avg_pos_err", "avg_pos_err_ci95", "avg_dist_err", "avg_dist_err_ci95", "success_rate",
        "success_rate_ci95_low", "success_rate_ci95_high", "reached_rate", "collided_rate", "steps", "steps_ci95")


def row(leader, leader_kind: str, formation: str, ff_source: str, kappa: float | None, gives_way: str,
        episodes: int, seed: int, spawn_radius: float = FollowerConfig().spawn_radius) -> dict:
    """One FF + PD evaluation; ``kappa=None``: no limit on the leader."""
    feas = FeasibilityConfig() if kappa is None else FeasibilityConfig(
        enabled=True, kappa=kappa, formation=FormationConfig(name=formation), gives_way=gives_way)
    cfg = FormationEnvConfig(formation=FormationConfig(name=formation), feasibility=feas,
                             follower=FollowerConfig(spawn_radius=spawn_radius),
                             control=controller_config("ff+pd", ControlConfig(ff_source=ff_source)))
    t0 = time.perf_counter()
    s, _ = evaluate(lambda b: FormationEnv(cfg, batch_size=[b], leader_policy=leader), episodes, seed=seed)
    out = {"leader": leader_kind, "formation": formation, "ff_source": ff_source, "kappa": kappa,
           "gives_way": gives_way if kappa is not None else None, **{k: s[k] for k in KEYS},
           "wall_s": time.perf_counter() - t0}
    print(f"{leader_kind:8s} {formation:8s} ff={ff_source:8s} kappa={kappa!s:5s} {out['gives_way']!s:8s} "
          f"AvgPosErr {out['avg_pos_err']:.3f} AvgDistErr {out['avg_dist_err']:.3f} success "
          f"{100 * out['success_rate']:.1f} % steps {out['steps']:.1f} ({out['wall_s']:.1f} s)", flush=True)
    return out


def _line(r: dict) -> str:
    limit = "—" if r["kappa"] is None else f"κ = {r['kappa']:g}, {r['gives_way']} gives way"
    return (f"| {r['leader']} | {r['formation']} | {r['ff_source']} | {limit} | {r['avg_pos_err']:.4f} ± "
            f"{r['avg_pos_err_ci95']:.4f} | {r['avg_dist_err']:.4f} | {100 * r['success_rate']:.1f} "
            f"[{100 * r['success_rate_ci95_low']:.1f}, {100 * r['success_rate_ci95_high']:.1f}] | "
            f"{100 * r['reached_rate']:.1f} | {r['steps']:.1f} ± {r['steps_ci95']:.1f} |")


def markdown(rows: list[dict], sweep: list[dict], command: str, wall: float, episodes: int, seed: int,
             threads: int) -> str:
    head = ["| leader | formation | feed-forward | leader limit | AvgPosErr [m] | AvgDistErr [m] | success [%] | "
            "leader reached [%] | mean steps |", "|---|---|---|---|---|---|---|---|---|"]
    lines = [f"Command: `{command}`; {episodes} episodes per row from seed {seed}, FF + PD, nominal; total wall "
             f"{wall:.0f} s ({threads} thread(s)).", ""] + (head + [_line(r) for r in rows] if rows else [])
    if sweep:
        lines += ["", "Sweep of κ:", ""] + head + [_line(r) for r in sweep]
    return "\n".join(lines) + "\n"


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=cli.episodes_type, default=200)
    p.add_argument("--seed", type=cli.seed_type, default=0)
    p.add_argument("--leaders", nargs="+", default=["shipped", "pursuit"], choices=LEADER_KINDS)
    p.add_argument("--formations", nargs="+", default=["triangle", "line"], choices=FORMATIONS)
    p.add_argument("--kappa", type=kappa_type, default=0.9, help="the leader's feasibility margin, in (0, 1]")
    p.add_argument("--gives-way", nargs="+", default=["speed", "steering"], choices=("speed", "steering"))
    p.add_argument("--sweep", type=kappa_type, nargs="*", default=[0.6, 0.7, 0.8, 1.0],
                   help="further kappa values, FF + PD with both feed-forwards, the first --gives-way")
    p.add_argument("--pursuit-floor", type=cli.float_in(0.0, 1.0), default=None,
                   help="PursuitLeader(turn_slowdown_floor=...) for the 'pursuit' leader (default: none)")
    p.add_argument("--ff-sources", nargs="+", default=["backward", "intent"], choices=("backward", "intent"))
    p.add_argument("--sweep-only", action="store_true", help="only the kappa sweep (--sweep holds every kappa)")
    p.add_argument("--spawn-radius", type=spawn_radius_type, default=FollowerConfig().spawn_radius,
                   help="followers spawn within this distance of their slots [m] (0: on them)")
    p.add_argument("--threads", type=cli.threads_type, default=1)
    p.add_argument("--out", type=cli.output_dir, required=True)
    args = p.parse_args(argv)
    if "formation-aware" in args.leaders:
        p.error("argument --leaders: 'formation-aware' is not run here: that leader drives under the limit it was "
                "trained with, and this table sets the leader's limit itself (--kappa, --gives-way, --sweep); "
                "recipes/formation_baselines.py --leaders formation-aware runs it")
    if args.pursuit_floor is not None and "pursuit" not in args.leaders:
        p.error("argument --pursuit-floor: acts on the 'pursuit' leader only; add it to --leaders")
    torch.set_num_threads(args.threads)
    t_all = time.perf_counter()
    rows, sweep = [], []
    for kind in args.leaders:
        if kind == "pursuit" and args.pursuit_floor is not None:
            from hhypidrl.agents.scripted import PursuitLeader
            leader = PursuitLeader(turn_slowdown_floor=args.pursuit_floor)
        else:
            leader = make_leader_policy(kind)
        for formation in args.formations:
            def run(ff, kappa, way):
                return row(leader, kind, formation, ff, kappa, way, args.episodes, args.seed, args.spawn_radius)
            for ff in () if args.sweep_only else args.ff_sources:
                rows.append(run(ff, None, ""))
                rows += [run(ff, args.kappa, way) for way in args.gives_way]
            sweep += [run(ff, kappa, args.gives_way[0]) for kappa in args.sweep for ff in args.ff_sources]
    wall = time.perf_counter() - t_all
    command = "python recipes/hierarchy_options.py " + " ".join(sys.argv[1:] if argv is None else argv)
    args.out.mkdir(parents=True, exist_ok=True)
    result = {"command": command, "episodes": args.episodes, "seed": args.seed, "spawn_radius": args.spawn_radius,
              "pursuit_floor": args.pursuit_floor,
              "wall_s": wall, "rows": rows, "sweep": sweep}
    (args.out / "hierarchy.json").write_text(json.dumps(result, indent=2))
    (args.out / "hierarchy.md").write_text(markdown(rows, sweep, command, wall, args.episodes, args.seed, args.threads))
    print(f"wrote {args.out / 'hierarchy.md'} ({wall:.0f} s)")
    return result


if __name__ == "__main__":
    cli.run(main)                    # a bad input is one "error:" line, exit code 2
