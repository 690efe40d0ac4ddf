"""The trade-off over κ (issue 12): the leader's mission time against the formation's AvgPosErr.

    python recipes/kappa_pareto.py --out runs/kappa_pareto
    python recipes/kappa_pareto.py --trained triangle:0.7:runs/fa_tri_k0.7/best.pt \\
        --trained line:0.7:runs/fa_line_k0.7/best.pt --out docs/results/kappa_pareto

Every point on the same ``--episodes`` test episodes from ``--seed`` (nominal, deterministic leader), per formation F
of ``--formations``, for these leaders:

- the paper leader (``hhypidrl/assets/leader.pt``) under F's feasibility limit at each κ of ``--kappas`` (speed
  gives way; docs/hierarchy.md, "Choosing κ");
- formation-aware leaders: the one shipped for F (``hhypidrl/assets/leader_F.pt``) and each ``--trained F:KAPPA:PATH``
  (a ``best.pt`` of ``recipes/sac_leader.py --formation F --kappa KAPPA --observe-limit``); the env applies the
  limit stored in the checkpoint, which must be F's at KAPPA.

For each: the leader's success (it reached its target) and mean steps of its successful episodes, from the FF + PD
rollout with collisions off of :func:`hhypidrl.tracking_floor.floor_episodes` (the length the leader gives each
episode); FF + PD with the intent feed-forward and HM-DRL with the formation-aware residual shipped for F
(``hhypidrl/assets/followers_F_fa.pt`` with its ``ff_source``, ``residual_hold`` and ``a_scaling``, as
``recipes/evaluate_followers.py --leader formation-aware --formation F --controller hm-drl`` runs it), both with
collisions on (AvgPosErr, AvgDistErr, success); and the certified floor, the lower bound of
``recipes/tracking_bound.py`` on the AvgPosErr of any controller limited to ``v_f,max`` behind that leader
(``--no-floor`` skips it; ``--floor-iters`` primal-dual iterations).

Marked: the paper (leader test mean steps 48.1, Table 3; triangle HM-DRL AvgPosErr 0.191 m, Table 6; the paper
gives no line-formation number) and today's shipped pair, measured here: the paper leader without any limit with
FF + PD on the paper's backward feed-forward (every formation) and HM-DRL with ``followers_triangle.pt`` (triangle).
Writes ``pareto.json``, ``pareto.md`` and ``pareto.png`` into ``--out``.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import torch
from tqdm.auto import tqdm

from hhypidrl import cli
from hhypidrl.agents.followers import SHIPPED_FOLLOWERS, load_follower_policy, shipped_followers_path
from hhypidrl.agents.leader import (SHIPPED_LEADER, formation_aware_leader_path, leader_feasibility,
                                    make_leader_policy)
from hhypidrl.config import ControlConfig, FeasibilityConfig, FormationConfig, FormationEnvConfig
from hhypidrl.envs import make_formation_env
from hhypidrl.follower_eval import controller_config, evaluate
from hhypidrl.plotting.hierarchy import fig_kappa_pareto
from hhypidrl.runs import write_json
from hhypidrl.stats import mean_ci, proportion_ci
from hhypidrl.tracking_floor import error_sum_bounds, floor_episodes, per_episode_mean

PAPER = {"triangle": {"avg_pos_err": 0.191, "avg_dist_err": 0.203, "success_rate": 1.0, "leader_mean_steps": 48.1,
                      "label": "paper (Table 3: 48.1 steps; Table 6: 0.191 m)",
                      "source": "Table 3 (leader test: Average Step 48.1, 20 episodes, 100 % success) and Table 6 "
                                "(triangle HM-DRL: AvgPosErr 0.191 m, AvgDistErr 0.203 m, 20 episodes); the paper "
                                "gives no line-formation number (Fig. 11 only)"}}
KEYS = ("avg_pos_err", "avg_pos_err_ci95", "avg_dist_err", "avg_dist_err_ci95", "success_rate",
        "success_rate_ci95_low", "success_rate_ci95_high", "collided_rate")
kappa_type = cli.float_in(0.0, 1.0, lo_open=True)


def trained_type(text: str) -> tuple[str, float, Path]:
    """``--trained F:KAPPA:PATH`` -> ``(F, KAPPA, PATH)``; the file must exist."""
    parts = text.split(":", 2)
    if len(parts) != 3 or not all(parts):
        raise argparse.ArgumentTypeError(f"must be FORMATION:KAPPA:PATH (e.g. triangle:0.7:runs/fa_tri_k0.7/best.pt), "
                                         f"got {text!r}")
    formation, kappa, path = parts
    try:
        kappa = kappa_type(kappa)
    except argparse.ArgumentTypeError as err:
        raise argparse.ArgumentTypeError(f"{text!r}: KAPPA {err}") from None
    if not Path(path).is_file():
        raise argparse.ArgumentTypeError(f"{text!r}: no such checkpoint file {path}")
    return formation, kappa, Path(path)


def kappa_limit(formation: str, kappa: float) -> FeasibilityConfig:
    """Formation F's feasibility limit at ``kappa`` for the paper leader (speed gives way)."""
    return FeasibilityConfig(enabled=True, kappa=kappa, formation=FormationConfig(name=formation), gives_way="speed")


def check_trained(formation: str, kappa: float, path: Path) -> None:
    """A ``--trained`` checkpoint must carry formation F's limit at KAPPA (the limit the env applies)."""
    feas = leader_feasibility("shipped", path)
    if not feas.enabled or feas.formation.name != formation or not math.isclose(feas.kappa, kappa, abs_tol=1e-9):
        stored = (f"formation {feas.formation.name!r} at κ = {feas.kappa:g}" if feas.enabled else "no limit")
        raise SystemExit(f"error: --trained {formation}:{kappa:g}:{path}: the checkpoint was trained with {stored}; "
                         f"its stored limit is what the env applies (train with recipes/sac_leader.py --formation "
                         f"{formation} --kappa {kappa:g} --observe-limit)")


def leader_specs(formation: str, args) -> list[dict]:
    """The leader points of a formation: the paper leader at each κ, the formation-aware ones, the shipped pair."""
    specs = [{"family": "paper leader + limit", "leader": "paper leader", "checkpoint": SHIPPED_LEADER, "kappa": k,
              "feasibility": kappa_limit(formation, k)} for k in args.kappas]
    trained = [(formation_aware_leader_path(formation), "formation-aware (shipped)")]
    trained += [(path, "formation-aware (trained)") for f, _, path in args.trained if f == formation]
    for path, label in trained:
        feas = leader_feasibility("shipped", path)
        specs.append({"family": "formation-aware", "leader": label, "checkpoint": path, "kappa": feas.kappa,
                      "feasibility": feas})
    specs.append({"family": "shipped pair", "leader": "paper leader, no limit", "checkpoint": SHIPPED_LEADER,
                  "kappa": None, "feasibility": FeasibilityConfig()})
    return specs


def env_config(formation: str, feasibility: FeasibilityConfig, control: ControlConfig) -> FormationEnvConfig:
    return FormationEnvConfig(formation=FormationConfig(name=formation), feasibility=feasibility, control=control)


def measure(config: FormationEnvConfig, leader, policy, episodes: int, seed: int) -> dict:
    """One controller on the test episodes (one chunk: the same episodes as the floor's rollout)."""
    s, _ = evaluate(lambda b: make_formation_env(config, num_envs=b, leader_policy=leader), episodes, policy=policy,
                    seed=seed, chunk=episodes)
    return {k: s[k] for k in KEYS}


def leader_and_floor(config: FormationEnvConfig, leader, episodes: int, seed: int, iters: int | None) -> dict:
    """The leader's success and mean steps (successes), and the certified floor (``iters=None``: none)."""
    ep = floor_episodes(config, episodes, seed, leader)
    reached, steps = ep["reached"], ep["steps"].double()
    rate, lo, hi = proportion_ci(int(reached.sum()), episodes)
    mean, half = mean_ci(steps[reached]) if bool(reached.any()) else (None, None)
    out = {"leader_success_rate": rate, "leader_success_ci95_low": lo, "leader_success_ci95_high": hi,
           "leader_mean_steps": mean, "leader_mean_steps_ci95": None if half is None or math.isnan(half) else half,
           "floor": None}
    if iters is not None:
        t0 = time.perf_counter()
        b = error_sum_bounds(ep, iters=iters)
        lower, upper = per_episode_mean(b["lower"], ep["valid"]), per_episode_mean(b["upper"], ep["valid"])
        (m, h), (u, _) = mean_ci(lower), mean_ci(upper)
        out["floor"] = {"lower": m, "lower_ci95": h, "upper": u, "iters": iters,
                        "solve_wall_s": time.perf_counter() - t0}
    return out


def point(formation: str, spec: dict, residual, pair_residual, args) -> dict:
    """Every number of one leader point."""
    t0 = time.perf_counter()
    leader = make_leader_policy("shipped", spec["checkpoint"])
    feas = spec["feasibility"]
    ff_source = "backward" if spec["family"] == "shipped pair" else "intent"
    ffpd_cfg = env_config(formation, feas, controller_config("ff+pd", ControlConfig(ff_source=ff_source)))
    out = {"formation": formation, "family": spec["family"], "leader": spec["leader"],
           "checkpoint": str(spec["checkpoint"]), "kappa": spec["kappa"], "feasibility": feas.to_dict(),
           "episodes": args.episodes, "seed": args.seed,
           **leader_and_floor(ffpd_cfg, leader, args.episodes, args.seed, None if args.no_floor else args.floor_iters),
           "ff_pd": {"ff_source": ff_source, **measure(ffpd_cfg, leader, None, args.episodes, args.seed)}}
    policy, path = (pair_residual, shipped_followers_path("triangle")) if spec["family"] == "shipped pair" else \
        (residual, shipped_followers_path(formation, "formation-aware"))
    out["hm_drl"] = None
    if policy is not None:
        control = policy.residual_control(controller_config("hm-drl"))
        out["hm_drl"] = {"checkpoint": str(path), **{k: getattr(control, k) for k in policy.RESIDUAL_FIELDS},
                         **measure(env_config(formation, feas, control), leader, policy, args.episodes, args.seed)}
    out["wall_s"] = time.perf_counter() - t0
    return out


def _cell(r: dict | None) -> str:
    if r is None:
        return "—"
    return f"{r['avg_pos_err']:.4f} / {r['avg_dist_err']:.4f}, {100 * r['success_rate']:.1f}"


def markdown(result: dict) -> str:
    lines = [f"Command: `{result['command']}`; {result['episodes']} test episodes from seed {result['seed']} for every "
             f"point, nominal, deterministic leader; total wall {result['wall_s']:.0f} s ({result['threads']} "
             "thread(s)).", "",
             "Leader success = it reached its target; mean steps over its successful episodes. FF + PD on the intent "
             "feed-forward (the shipped pair: the paper's backward one); HM-DRL with the formation-aware residual "
             "shipped for the formation (the shipped pair: `followers_triangle.pt`). Floor: certified lower bound on "
             "the AvgPosErr of any controller limited to v_f,max behind that leader on these episodes.", "",
             "| formation | leader | κ | leader success [%] | leader mean steps (successes) | FF + PD AvgPosErr / "
             "AvgDistErr [m], success [%] | HM-DRL AvgPosErr / AvgDistErr [m], success [%] | floor [m] | wall [s] |",
             "|---|---|---|---|---|---|---|---|---|"]
    for p in result["points"]:
        steps = "—" if p["leader_mean_steps"] is None else f"{p['leader_mean_steps']:.1f}"
        ffpd = _cell(p["ff_pd"]) + (" (backward FF)" if p["ff_pd"]["ff_source"] == "backward" else "")
        floor = "—" if p["floor"] is None else f"{p['floor']['lower']:.4f}"
        kappa = "—" if p["kappa"] is None else f"{p['kappa']:g}"
        lines.append(f"| {p['formation']} | {p['leader']} | {kappa} | {100 * p['leader_success_rate']:.1f} | {steps} | "
                     f"{ffpd} | {_cell(p['hm_drl'])} | {floor} | {p['wall_s']:.0f} |")
    for r in result["references"]:
        lines.append(f"| {r['formation']} | paper (Tables 3, 6) | — | 100 | {r['leader_mean_steps']:g} | — | "
                     f"{_cell(r)} | — | — |")
    if result["references"]:
        lines += ["", "Paper: " + "; ".join(r["source"] for r in result["references"]) + "."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--formations", nargs="+", default=["triangle", "line"])
    p.add_argument("--kappas", nargs="+", type=kappa_type, default=[0.6, 0.7, 0.8, 0.9, 1.0],
                   help="the paper leader's limits, each in (0, 1]")
    p.add_argument("--trained", type=trained_type, action="append", default=[], metavar="F:KAPPA:PATH",
                   help="a formation-aware leader trained for formation F at KAPPA (repeatable)")
    p.add_argument("--episodes", type=cli.episodes_type, default=200)
    p.add_argument("--seed", type=cli.seed_type, default=0)
    p.add_argument("--floor-iters", type=cli.int_in(1, 10**7), default=4000,
                   help="primal-dual iterations of the certified floor")
    p.add_argument("--no-floor", action="store_true", help="skip the certified floor (its solve is most of the time)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--threads", type=cli.threads_type, default=1)
    p.add_argument("--out", type=cli.output_dir, default=Path("runs/kappa_pareto"))
    args = p.parse_args(argv)
    for f, kappa, path in args.trained:
        if f not in args.formations:
            raise SystemExit(f"error: --trained {f}:{kappa:g}:{path}: formation {f!r} is not among --formations "
                             f"({', '.join(args.formations)})")
        check_trained(f, kappa, path)
    for f in args.formations:
        if not shipped_followers_path(f, "formation-aware").exists():
            have = sorted(q.stem[len("followers_"):-len("_fa")] for q in SHIPPED_FOLLOWERS.glob("followers_*_fa.pt"))
            raise SystemExit(f"error: no formation-aware residual is shipped for formation {f!r} (shipped for: "
                             f"{', '.join(have) or 'none'}); train one with recipes/sac_followers_per.py --leader "
                             f"formation-aware --formation {f}")
        formation_aware_leader_path(f)                       # a CheckpointError naming the formations that have one
    torch.set_num_threads(args.threads)
    t_all = time.perf_counter()
    plan = [(f, spec) for f in args.formations for spec in leader_specs(f, args)]
    residuals = {f: load_follower_policy(shipped_followers_path(f, "formation-aware")) for f in args.formations}
    pair = load_follower_policy(shipped_followers_path("triangle")) if "triangle" in args.formations else None
    points = []
    with tqdm(plan, desc="kappa pareto", unit="point", disable=args.no_progress, dynamic_ncols=True) as bar:
        for f, spec in bar:
            bar.set_postfix_str(f"{f}, {spec['leader']}, κ={spec['kappa']}")
            points.append(point(f, spec, residuals[f], pair if f == "triangle" else None, args))
            q = points[-1]
            bar.write(f"{f:8s} {q['leader']:26s} κ={q['kappa']!s:5s} leader {100 * q['leader_success_rate']:.1f} % "
                      f"{q['leader_mean_steps'] or float('nan'):.1f} steps | FF + PD {q['ff_pd']['avg_pos_err']:.4f} | "
                      f"HM-DRL {q['hm_drl']['avg_pos_err'] if q['hm_drl'] else float('nan'):.4f} | floor "
                      f"{q['floor']['lower'] if q['floor'] else float('nan'):.4f} ({q['wall_s']:.0f} s)")
    references = [{"formation": f, **PAPER[f]} for f in args.formations if f in PAPER]
    command = "python recipes/kappa_pareto.py " + " ".join(sys.argv[1:] if argv is None else argv)
    result = {"command": command, "episodes": args.episodes, "seed": args.seed, "formations": args.formations,
              "kappas": args.kappas, "floor_iters": None if args.no_floor else args.floor_iters,
              "threads": args.threads, "wall_s": time.perf_counter() - t_all, "points": points,
              "references": references}
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(result, args.out / "pareto.json")
    (args.out / "pareto.md").write_text(markdown(result))
    fig_kappa_pareto(points, references, args.out / "pareto.png", args.formations)
    print(f"wrote {args.out / 'pareto.json'}, pareto.md, pareto.png ({result['wall_s']:.0f} s)")
    return result


if __name__ == "__main__":
    cli.run(main)
