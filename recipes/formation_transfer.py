"""Every named formation and held-out random ones behind the formation-aware leader, paired (issue 21; docs/formations_any.md).

    python recipes/formation_transfer.py --out docs/results/formation_transfer
    python recipes/formation_transfer.py --random 30 --followers-general general --out docs/results/formation_transfer

Per formation: the named ones (``--formations``) and ``--random`` held-out random formations
(``hhypidrl.formation_sampler``, split ``held-out``, N 2 … 6 by default; no training formation is among them). Each is
driven by the formation-aware leader shipped for it, or by the triangle's under that formation's own limit (the
leader observes its feasible steering interval; ``agents.leader.formation_aware_leader_for``). On the same
``--episodes`` from ``--seed``:

- the leader: success and mean steps;
- FF + PD on the paper's gains (the intent feed-forward: the formation-aware hierarchy's law), the baseline;
- FF + P on deadbeat gains (``--gains deadbeat``, docs/gains.md);
- the specialist residual where one is shipped for the formation behind its leader (``followers_<F>_fa.pt``), and on
  the other formations of 3 followers the triangle's deployed as it is (what a user without a residual of their own
  would try);
- a formation-general residual where given (``--followers-general``).

Each is paired with FF + PD on the same episodes (95 % intervals). Writes ``transfer.json``, ``transfer.md`` and
``transfer.png`` (the paired differences per formation, and the leader's success) to ``--out``.
"""
from __future__ import annotations

import argparse
import time

import torch
from tqdm import tqdm

from hhypidrl import cli
from hhypidrl.agents.followers import load_follower_policy, shipped_followers_path
from hhypidrl.agents.general import resolve_general
from hhypidrl.agents.leader import formation_aware_leader_for, make_leader_policy
from hhypidrl.config import ControlConfig, FormationConfig, FormationEnvConfig, RandomFormationConfig
from hhypidrl.control import gain_fields
from hhypidrl.follower_eval import controller_config, evaluate_config, paired_difference
from hhypidrl.formation_sampler import random_formations
from hhypidrl.runs import write_json

NAMED = ("triangle", "line", "square", "rectangle", "v", "diamond")      # "wedge" is "v"
KEYS = ("avg_pos_err", "avg_pos_err_ci95", "avg_dist_err", "avg_dist_err_ci95", "success_rate", "reached_rate",
        "steps", "steps_ci95", "accel_p95", "jerk_p95")


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--formations", nargs="*", choices=NAMED, default=list(NAMED), help="named formations")
    p.add_argument("--random", type=cli.int_in(0, 10000), default=20, help="held-out random formations")
    p.add_argument("--random-config", type=cli.config_json(RandomFormationConfig), default=RandomFormationConfig(),
                   metavar="JSON", help="RandomFormationConfig fields of the random formations, e.g. '{\"n_max\": 4}'")
    p.add_argument("--followers-general", type=cli.followers_file, default=None,
                   help="a formation-general residual to test beside the specialists ('general': the shipped one)")
    cli.add_episode_flags(p)
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--out", type=cli.output_dir, required=True)
    args = p.parse_args(argv)
    if not args.formations and args.random == 0:
        p.error("nothing to test: give --formations or --random N > 0")
    if args.episodes < 2:
        p.error("--episodes must be >= 2: every controller is paired with FF + PD")
    return args


def _run(cfg, leader, args, policy=None) -> dict:
    return evaluate_config(cfg, args.episodes, leader=leader, policy=policy, seed=args.seed, device=args.device)


def formation_row(formation: FormationConfig, label: str, args, general) -> dict:
    path, feasibility, note = formation_aware_leader_for(formation)
    leader = make_leader_policy("formation-aware", path, args.device, formation=formation.name)
    base = FormationEnvConfig(formation=formation, feasibility=feasibility, control=ControlConfig(ff_source="intent"))
    ff_pd = base.replace(control=controller_config("ff+pd", base.control))
    runs = {"ff+pd": _run(ff_pd, leader, args),
            "deadbeat": _run(ff_pd.replace(control=ff_pd.control.replace(**gain_fields("deadbeat", base.world.dt))),
                             leader, args)}
    specialist = shipped_followers_path(formation.name, "formation-aware")
    own = not formation.offsets and specialist.exists()
    triangle = shipped_followers_path("triangle", "formation-aware")
    residuals = {"specialist": specialist if own else None,
                 "triangle residual": triangle if len(formation.slots()) == 3 and not own else None,
                 "general": general}
    for name, file in residuals.items():
        if file is None:
            continue
        policy = load_follower_policy(file, device=args.device)
        cfg = base.replace(control=policy.residual_control(base.control))
        if why := policy.mismatch(cfg):
            raise SystemExit(f"error: {file}: {why}")
        runs[name] = _run(cfg, leader, args, policy)
    row = {"formation": label, "offsets": [list(o) for o in formation.slots()], "n": len(formation.slots()),
           "leader": path.name, "leader_note": note, "kappa": feasibility.kappa,
           "residuals": {k: str(v) for k, v in residuals.items() if v is not None}}
    for name, r in runs.items():
        row[name] = {k: r[k] for k in KEYS}
        if name != "ff+pd":
            row[name]["paired_vs_ff_pd"] = {k: list(paired_difference(r, runs["ff+pd"], k))
                                            for k in ("avg_pos_err", "avg_dist_err")}
    return row


def main(argv=None) -> dict:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    todo = [(FormationConfig(name=n), n) for n in args.formations]
    todo += [(f, f"random {k}") for k, f in enumerate(random_formations(args.random, "held-out", args.random_config))]
    rows, general = [], resolve_general(args.followers_general)
    for formation, label in tqdm(todo, disable=args.no_progress, desc="formations"):
        rows.append(formation_row(formation, label, args, general))
    summary = {"episodes": args.episodes, "seed": args.seed, "random_config": args.random_config.to_dict(),
               "rows": rows, "wall_s": time.perf_counter() - t0}
    from hhypidrl.plotting.transfer import fig_formation_transfer
    summary["figure"] = str(fig_formation_transfer(rows, args.out / "transfer.png"))
    write_json(summary, args.out / "transfer.json")
    (args.out / "transfer.md").write_text(table(summary))
    print(table(summary))
    return summary


def table(s: dict) -> str:
    rows = s["rows"]
    extra = [c for c in ("specialist", "triangle residual", "general") if any(c in r for r in rows)]
    out = [f"{s['episodes']} test episodes from seed {s['seed']} per formation, behind the formation-aware leader "
           f"(shipped for the formation, else the triangle's under the formation's own limit). AvgPosErr [m]; paired "
           f"differences vs FF + PD (paper gains, intent feed-forward) with 95 % intervals. Wall {s['wall_s']:.0f} s.\n",
           "| formation | N | leader | leader success, steps | FF + PD | deadbeat − FF + PD | "
           + " | ".join(f"{c} − FF + PD" for c in extra) + " |",
           "|---|---|---|---|---|---|" + "---|" * len(extra)]
    for r in rows:
        cells = []
        for c in ("deadbeat", *extra):
            if c not in r:
                cells.append("—")
                continue
            d, h = r[c]["paired_vs_ff_pd"]["avg_pos_err"]
            cells.append(f"{r[c]['avg_pos_err']:.4f} ({d:+.4f} ± {h:.4f})")
        f = r["ff+pd"]
        out.append(f"| {r['formation']} | {r['n']} | {r['leader']} | {100 * f['reached_rate']:.1f} %, "
                   f"{f['steps']:.1f} | {f['avg_pos_err']:.4f} | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    cli.run(main)
