"""Ablation and robustness study (paper Table 7; SPEC §8, §9) as a resumable sweep of Ray tasks.

    python recipes/ablation.py --study docs/results/ablation/study --out docs/results/ablation   # the full study (hours of CPU)
    python recipes/ablation.py --seeds 1 --frames-per-run 2048 --episodes 20 --study runs/ablation_smoke
    python recipes/ablation.py --address auto                               # on a running Ray cluster
    python recipes/ablation.py --report-only                                # table and figure from finished runs

For every formation (triangle, line) and condition (nominal, disturbed: hhypidrl.config.DISTURBANCE_PRESETS)
it trains cases 1 RL only, 2 FF+RL, 3 PD+RL, 4 FF+PD+RL for each seed (FollowerTrainer, quick preset,
``--frames-per-run`` env frames of training each, ``--minutes-per-run`` only a safety cap whose use is
reported), and tests every kept policy (``best.pt``) and the non-learning
FF+PD and PD on ``--episodes`` episodes from seed ``--test-seed``. Each run is one Ray task in
``<study>/<run>/`` (``result.json`` when finished, ``train/`` the run folder): rerunning the command
skips finished runs and resumes interrupted ones from their checkpoint. Writes ``ablation.json``
(every run), ``ablation.md`` (mean +- 95 % interval over seeds, the paper's Table 7 beside ours) and
``ablation.png`` (grouped bars with intervals) to ``--out`` (default: the study folder).
"""
from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
from pathlib import Path

import torch

from hhypidrl import cli
from hhypidrl.agents.followers import load_follower_policy
from hhypidrl.agents.leader import load_leader_policy
from hhypidrl.checkpoints import CheckpointError
from hhypidrl.config import (DISTURBANCE_PRESETS, ControlConfig, FormationConfig, FormationEnvConfig,
                             disturbance_preset)
from hhypidrl.config.base import parse_overrides
from hhypidrl.config.follower_sac import FOLLOWER_PRESETS
from hhypidrl.envs.factory import make_formation_env
from hhypidrl.follower_eval import evaluate
from hhypidrl.runs import write_json
from hhypidrl.stats import mean_ci
from hhypidrl.sweeps import Run, grid, read_result, run_study
from hhypidrl.training.followers import FollowerTrainer

FORMATION_NAMES = FormationConfig.__dataclass_fields__["name"].metadata["choices"]
# case -> (paper label, controllers, ControlConfig switches). RL only gets a residual scale of
# v_f,max: at the paper's 1 m/s it could not keep up with a leader driving at 3 m/s at all.
CASES = {
    "rl": ("①", "RL only", dict(use_ff=False, use_pd=False, use_rl=True, a_scaling=5.4)),
    "ff+rl": ("②", "FF + RL", dict(use_ff=True, use_pd=False, use_rl=True)),
    "pd+rl": ("③", "PD + RL", dict(use_ff=False, use_pd=True, use_rl=True)),
    "ff+pd+rl": ("④", "FF + PD + RL", dict(use_ff=True, use_pd=True, use_rl=True)),
    "ff+pd": ("", "FF + PD (no learning)", dict(use_ff=True, use_pd=True, use_rl=False)),
    "pd": ("", "PD (no learning)", dict(use_ff=False, use_pd=True, use_rl=False)),
}
LEARNED = ("rl", "ff+rl", "pd+rl", "ff+pd+rl")
# paper Table 7 (triangle, nominal, one run of 20 episodes): AvgPosErr [m], success, AvgDistErr [m]
PAPER_TABLE7 = {"rl": (1.399, 0.90, 0.626), "ff+rl": (0.312, 1.00, 0.160), "pd+rl": (0.600, 0.95, 0.145),
                "ff+pd+rl": (0.191, 1.00, 0.203)}
# the budget of a learned run: what 10 minutes of one core gave the published study (74 880 - 118 848 frames, median
# about 115 000), fixed in frames so that the study does not depend on the machine's speed
FRAMES_PER_RUN = 115_200
METRICS = (("avg_pos_err", "AvgPosErr [m]", 1.0), ("success_rate", "success [%]", 100.0),
           ("avg_dist_err", "AvgDistErr [m]", 1.0))


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--study", type=cli.output_dir, default=Path("runs/ablation"), help="study folder (one folder per run)")
    p.add_argument("--out", type=cli.output_dir, default=None, help="where ablation.{json,md,png} go (default: --study)")
    p.add_argument("--formations", nargs="+", default=["triangle", "line"], choices=FORMATION_NAMES)
    p.add_argument("--conditions", nargs="+", default=["nominal", "disturbed"], choices=sorted(DISTURBANCE_PRESETS))
    p.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    p.add_argument("--seeds", type=cli.int_in(1, 1000), default=3, help="training seeds 0..S-1 per learned case")
    p.add_argument("--frames-per-run", type=cli.int_in(1, 10**10), default=FRAMES_PER_RUN,
                   help="training budget per learned run in env frames (the same result on a slow or busy machine)")
    p.add_argument("--minutes-per-run", type=cli.float_in(0.0, 1e4), default=60.0,
                   help="safety cap on a run's training wall time (0 = none); a run it stops is named in the report")
    p.add_argument("--set", nargs="*", action="extend", default=[], metavar="FIELD=VALUE", help="override FollowerSACConfig fields")
    p.add_argument("--episodes", type=cli.episodes_type, default=200, help="test episodes per run")
    p.add_argument("--test-seed", type=cli.seed_type, default=0)
    p.add_argument("--num-cpus", type=cli.int_in(1, 4096), default=None, help="local Ray CPUs = runs at once (default: all cores)")
    p.add_argument("--address", default=None, help="Ray cluster address (default: start a local Ray)")
    p.add_argument("--report-only", action="store_true", help="only aggregate the runs that have finished")
    args = p.parse_args(argv)
    if args.report_only and args.address is not None:
        p.error("--address is the Ray cluster that runs the study; --report-only runs nothing (give one of them)")
    return args


def check_study_folder(study: Path, runs: list[Run]) -> None:
    """``--report-only`` reads a study: a folder holding some of its run folders. A training run folder (its
    ``config.json``) or a folder with none of the expected runs is refused, naming ``--study``, rather than
    reported as a study with no finished runs."""
    if not study.is_dir():
        raise SystemExit(f"error: --study {study} does not exist (nothing to report)")
    if (study / "config.json").exists():
        raise SystemExit(f"error: --study {study} is a training run folder (it holds config.json), not an ablation "
                         "study (a folder of run folders such as triangle_nominal_ff+pd)")
    if not any((study / r.name).is_dir() for r in runs):
        raise SystemExit(f"error: --study {study} holds none of this study's {len(runs)} run folders (e.g. "
                         f"{runs[0].name}): not an ablation study, or one of other --formations / --conditions / "
                         "--cases / --seeds")


def study_runs(args) -> list[Run]:
    """The non-learning baselines once (first: they take seconds), then every learned case of every
    formation and condition for seed 0, then for seed 1, ..."""
    train = {"max_frames": args.frames_per_run, "max_minutes": args.minutes_per_run, "threads": 1,
             **parse_overrides(args.set)}
    FOLLOWER_PRESETS["quick"].replace(**train)
    formations = [(f, {"formation": f}) for f in args.formations]
    conditions = [(c, {"condition": c}) for c in args.conditions]
    learned = [(c, {"case": c}) for c in args.cases if c in LEARNED]
    baselines = [(c, {"case": c, "seed": 0}) for c in args.cases if c not in LEARNED]
    seeds = [(f"s{s}", {"seed": s}) for s in range(args.seeds)]
    learned_runs = sorted(grid(formations, conditions, learned, seeds), key=lambda r: r.params["seed"])
    runs = grid(formations, conditions, baselines) + learned_runs  # seed by seed: a partial study covers every cell
    common = {"episodes": args.episodes, "test_seed": args.test_seed, "train": train}
    return [Run(r.name, {**r.params, **common}) for r in runs]


def env_config(params: dict) -> FormationEnvConfig:
    return FormationEnvConfig(formation=FormationConfig(name=params["formation"]),
                              control=ControlConfig(**CASES[params["case"]][2]),
                              disturbance=disturbance_preset(params["condition"]), leader_deterministic=False)


def _train(env_cfg: FormationEnvConfig, params: dict, train_dir: Path, leader) -> tuple:
    """Train (or resume) one learned case; ``trained.json`` marks a finished training (whose replay buffer
    the trainer does not keep)."""
    marker = train_dir / "trained.json"
    if not marker.exists():
        resume = (train_dir / "checkpoint.json").exists()
        if not resume and train_dir.exists():
            shutil.rmtree(train_dir)
        train_cfg = FOLLOWER_PRESETS["quick"].replace(**params["train"])
        trainer = FollowerTrainer(train_dir, train_cfg, env_cfg, seed=params["seed"], resume=resume, progress=False,
                                  leader_policy=leader)
        if resume:
            trainer.extend_budget(**{k: v for k, v in params["train"].items() if k in trainer.BUDGET_FIELDS})
        res = trainer.run()
        write_json({k: res[k] for k in ("frames", "episodes", "updates", "wall_s", "best_score", "stopped_by")}, marker)
    try:                                              # JSON only: nothing in a study folder is unpickled
        trained = json.loads(marker.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise CheckpointError(f"{marker}: not a readable training record ({err}); delete it to train the run "
                              "again") from None
    return load_follower_policy(train_dir / "best.pt"), trained


def train_and_test(params: dict, run_dir: Path) -> dict:
    """One run of the study (a Ray task): train if the case learns, then test on the test episodes."""
    leader = load_leader_policy()
    env_cfg = env_config(params)
    out: dict = {"params": params}
    policy = None
    if env_cfg.control.use_rl:
        policy, out["train"] = _train(env_cfg, params, run_dir / "train", leader)
    cfg = env_cfg.replace(leader_deterministic=True)
    summary, _ = evaluate(lambda b: make_formation_env(cfg, num_envs=b, leader_policy=leader), params["episodes"],
                          policy=policy, seed=params["test_seed"])
    out["test"] = summary
    return out


def aggregate(results: dict[str, dict]) -> list[dict]:
    """One row per (formation, condition, case): mean and 95 % interval over seeds of each metric (Student's t:
    3 seeds are too few for the normal one), or for a single run the interval over its test episodes."""
    groups: dict[tuple, list[dict]] = {}
    for res in results.values():
        p = res["params"]
        groups.setdefault((p["formation"], p["condition"], p["case"]), []).append(res)
    forms = list(dict.fromkeys(g[0] for g in groups))
    conds = list(dict.fromkeys(g[1] for g in groups))
    cases = list(CASES)
    rows = []
    for (form, cond, case), runs in sorted(groups.items(), key=lambda kv: (forms.index(kv[0][0]), conds.index(kv[0][1]),
                                                                           cases.index(kv[0][2]))):
        row = {"formation": form, "condition": cond, "case": case, "runs": len(runs),
               "seeds": sorted(r["params"]["seed"] for r in runs), "over": "seeds" if len(runs) > 1 else "episodes"}
        for key, _, _ in METRICS:
            values = [r["test"][key] for r in runs]
            if len(runs) > 1:
                row[key], row[key + "_ci95"] = mean_ci(values, dist="t")
                if key == "success_rate":              # a rate stays in [0, 1]: clip the interval for display
                    row["success_rate_interval"] = (max(0.0, row[key] - row[key + "_ci95"]),
                                                    min(1.0, row[key] + row[key + "_ci95"]))
            elif key == "success_rate":
                t = runs[0]["test"]
                row[key], row[key + "_ci95"] = t[key], (t["success_rate_ci95_high"] - t["success_rate_ci95_low"]) / 2
                row["success_rate_interval"] = (t["success_rate_ci95_low"], t["success_rate_ci95_high"])
            else:
                row[key], row[key + "_ci95"] = values[0], runs[0]["test"][key + "_ci95"]
        train = [r["train"]["wall_s"] for r in runs if "train" in r]
        row["train_min_per_run"] = sum(train) / len(train) / 60 if train else 0.0
        rows.append(row)
    return rows


def _fmt(row: dict, key: str, scale: float) -> str:
    m, h = row[key] * scale, row[key + "_ci95"] * scale
    digits = 1 if scale == 100.0 else 3
    if key == "success_rate":
        lo, hi = (100 * x for x in row["success_rate_interval"])
        return f"{m:.1f} [{lo:.1f}, {hi:.1f}]"
    return f"{m:.{digits}f}" if math.isnan(h) else f"{m:.{digits}f} ± {h:.{digits}f}"


def markdown_table(rows: list[dict], args) -> str:
    head = ("| formation | condition | case | controllers | runs (interval over) | "
            + " | ".join(name for _, name, _ in METRICS) + " | paper (Table 7) | train min/run |")
    lines = [head, "|" + "---|" * (9)]
    for r in rows:
        label, ctrl, _ = CASES[r["case"]]
        paper = PAPER_TABLE7.get(r["case"]) if (r["formation"], r["condition"]) == ("triangle", "nominal") else None
        ptxt = f"{paper[0]:.3f} m, {100 * paper[1]:.0f} %, {paper[2]:.3f} m" if paper else "—"
        lines.append(f"| {r['formation']} | {r['condition']} | {label} | {ctrl} | {r['runs']} ({r['over']}) | "
                     + " | ".join(_fmt(r, k, s) for k, _, s in METRICS) + f" | {ptxt} | {r['train_min_per_run']:.1f} |")
    note = (f"\n{args.episodes} test episodes per run from seed {args.test_seed}; intervals are 95 %: over training "
            "seeds (Student's t, n − 1 degrees of freedom; success clipped to [0, 100]) where a case has several "
            "runs, else over that run's test episodes (normal for errors, Wilson for success). The paper's figures are one run of 20 "
            "episodes, triangle, nominal.\n")
    return "\n".join(lines) + "\n" + note + _full_vs_ffpd(rows)


def _full_vs_ffpd(rows: list[dict]) -> str:
    """Per formation and condition: AvgPosErr of case 4 minus FF + PD, with case 4's interval."""
    by = {(r["formation"], r["condition"], r["case"]): r for r in rows}
    out = []
    for (form, cond, case), r in by.items():
        base = by.get((form, cond, "ff+pd"))
        if case != "ff+pd+rl" or base is None:
            continue
        diff, h = r["avg_pos_err"] - base["avg_pos_err"], r["avg_pos_err_ci95"]
        verdict = ("lower" if diff + h < 0 else "higher" if diff - h > 0 else "not distinguishable") \
            if not math.isnan(h) else "no interval (one seed)"
        out.append(f"- {form}, {cond}: ④ − FF+PD AvgPosErr = {diff:+.3f} m (④ interval ± {h:.3f} m): {verdict}")
    return ("\n④ against FF + PD:\n" + "\n".join(out) + "\n") if out else ""


def _error_bar(row: dict | None, key: str, scale: float) -> tuple[float, float]:
    """Distances below and above the bar: the 95 % interval (for success, the clipped one)."""
    if row is None or math.isnan(row[key + "_ci95"]):
        return 0.0, 0.0
    if key == "success_rate":
        lo, hi = row["success_rate_interval"]
        return max(0.0, row[key] - lo) * scale, max(0.0, hi - row[key]) * scale   # Wilson at 0 %: lo = 1e-18
    return row[key + "_ci95"] * scale, row[key + "_ci95"] * scale


def figure(rows: list[dict], path: Path) -> None:
    """Grouped bars (cases x conditions) with 95 % intervals: AvgPosErr and success, one column per formation."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter
    forms = list(dict.fromkeys(r["formation"] for r in rows))
    conds = list(dict.fromkeys(r["condition"] for r in rows))
    cases = [c for c in CASES if any(r["case"] == c for r in rows)]
    by = {(r["formation"], r["condition"], r["case"]): r for r in rows}
    fig, axes = plt.subplots(2, len(forms), figsize=(5.5 * len(forms), 6.5), squeeze=False)
    width = 0.8 / max(1, len(conds))
    for j, form in enumerate(forms):
        for i, (key, name, scale) in enumerate((METRICS[0], METRICS[1])):
            ax = axes[i][j]
            for k, cond in enumerate(conds):
                xs = [c + (k - (len(conds) - 1) / 2) * width for c in range(len(cases))]
                rs = [by.get((form, cond, c)) for c in cases]
                ys = [r[key] * scale if r else float("nan") for r in rs]
                lows, highs = zip(*(_error_bar(r, key, scale) for r in rs))
                ax.bar(xs, ys, width, yerr=[lows, highs], capsize=3, label=cond)
            ax.set_xticks(range(len(cases)), [(CASES[c][0] + " " if CASES[c][0] else "") + c for c in cases],
                          rotation=30, fontsize=8)
            ax.set_ylabel(name)
            if key == "avg_pos_err":
                ax.set_yscale("log")                  # RL only sits at ~5 m; ④ against FF + PD is the story
                ax.yaxis.set_major_formatter(FuncFormatter(lambda y, _: f"{y:g}"))
                ax.yaxis.set_minor_formatter(FuncFormatter(
                    lambda y, _: f"{y:g}" if round(y, 3) in (0.2, 0.3, 0.5, 2.0, 3.0, 5.0) else ""))
            ax.set_title(f"{form}: {name}")
            ax.grid(axis="y", alpha=0.3)
        axes[0][j].legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> dict:
    args = parse_args(argv)
    torch.set_num_threads(1)
    runs = study_runs(args)
    out_dir = args.out or args.study
    if args.report_only:
        check_study_folder(args.study, runs)
        results = {r.name: res for r in runs if (res := read_result(args.study / r.name)) is not None}
        failed, wall = {}, 0.0
    else:
        cap = f", cap {args.minutes_per_run:g} min" if args.minutes_per_run else ""
        print(f"study {args.study}: {len(runs)} runs ({args.seeds} seed(s), {args.frames_per_run} frames of training "
              f"each{cap})")
        outcome = run_study(args.study, runs, train_and_test, address=args.address, num_cpus=args.num_cpus,
                            on_result=lambda name, res: print(f"done {name}: AvgPosErr {res['test']['avg_pos_err']:.3f} m, "
                                                              f"success {100 * res['test']['success_rate']:.1f} %",
                                                              flush=True))
        results, failed, wall = outcome.results, outcome.failed, outcome.wall_s
        print(f"{len(outcome.skipped)} run(s) were already finished; {len(failed)} failed; wall {wall:.0f} s")
        for name, err in failed.items():
            print(f"FAILED {name}:\n{err}", file=sys.stderr)
    rows = aggregate(results)
    table = markdown_table(rows, args)
    capped = sorted(name for name, res in results.items() if res.get("train", {}).get("stopped_by") == "max_minutes")
    if capped:
        print(f"warning: the wall-time cap (--minutes-per-run) stopped {len(capped)} run(s) before their frame budget, "
              f"so their results depend on this machine's speed: {', '.join(capped)}")
    report = {"command": "python recipes/ablation.py " + " ".join(sys.argv[1:] if argv is None else argv),
              "runs_expected": len(runs), "runs_finished": len(results), "failed": sorted(failed),
              "stopped_by_wall_cap": capped, "wall_s_this_call": wall, "rows": rows, "runs": results}
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(report, out_dir / "ablation.json")
    (out_dir / "ablation.md").write_text(table)
    written = [out_dir / "ablation.json", out_dir / "ablation.md"]
    if rows:
        figure(rows, out_dir / "ablation.png")
        written.append(out_dir / "ablation.png")
    print(table)
    print(f"wrote {', '.join(map(str, written))}" + ("" if rows else " (no finished runs yet: no figure)"))
    if failed:
        raise SystemExit(f"error: {len(failed)} run(s) failed: {', '.join(sorted(failed))} (see above; rerun to "
                         "retry them)")
    return report


if __name__ == "__main__":
    cli.run(main)
