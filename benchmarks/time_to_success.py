"""Time-to-success of finished runs, read from their logs (trains nothing).

    python benchmarks/time_to_success.py --leader runs/q1 --followers runs/f1 runs/g8 [--json OUT] [--plot PNG]

Leader: the first evaluation whose ``eval/success_rate`` reaches ``--leader-threshold`` (99 %).
Followers: the first evaluation whose ``eval/avg_pos_err`` is below the FF+PD baseline's
``eval/ff_pd_avg_pos_err`` logged beside it (``criterion = first``), and the first after which every
later evaluation stays below it (``criterion = sustained``). Each reports the trainer's wall time
(``eval/wall_s``), env frames (the log step) and optimisation steps (``eval/updates``) at that
evaluation, or ``None`` where the run never got there (with its best value). ``--plot`` draws the followers'
validation curves against frames and wall time.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from hhypidrl import cli
from hhypidrl.runs import read_scalar


def _at(run_dir, frames: float) -> dict:
    out = {"frames": int(frames)}
    for key, name in (("wall_s", "eval/wall_s"), ("updates", "eval/updates")):
        steps, values = read_scalar(run_dir, name)
        out[key] = dict(zip(steps, values)).get(frames)
    return out


def leader_time_to_success(run_dir, threshold: float = 0.99) -> dict:
    steps, rates = read_scalar(run_dir, "eval/success_rate")
    if not steps:
        raise FileNotFoundError(f"no eval/success_rate log under {run_dir}")
    row = {"run": str(run_dir), "criterion": f"eval success_rate >= {threshold}", "evals": len(steps),
           "best": max(rates)}
    hit = next((s for s, r in zip(steps, rates) if r >= threshold), None)
    return {**row, **(_at(run_dir, hit) if hit is not None else {"frames": None, "wall_s": None, "updates": None})}


def followers_time_to_success(run_dir, sustained: bool = False) -> dict:
    steps, err = read_scalar(run_dir, "eval/avg_pos_err")
    base_steps, base = read_scalar(run_dir, "eval/ff_pd_avg_pos_err")
    if not steps or not base_steps:
        raise FileNotFoundError(f"no eval/avg_pos_err and eval/ff_pd_avg_pos_err logs under {run_dir}")
    baseline = dict(zip(base_steps, base))
    pairs = [(s, e, baseline[s]) for s, e in zip(steps, err) if s in baseline]
    rule = "from then on" if sustained else "first"
    row = {"run": str(run_dir), "criterion": f"eval avg_pos_err < ff_pd_avg_pos_err ({rule})", "evals": len(pairs),
           "best": min(e for _, e, _ in pairs), "ff_pd_avg_pos_err": pairs[-1][2]}
    below = [e < b for _, e, b in pairs]
    if sustained:
        hit = next((pairs[i][0] for i in range(len(pairs)) if all(below[i:])), None)
    else:
        hit = next((s for (s, _, _), ok in zip(pairs, below) if ok), None)
    return {**row, **(_at(run_dir, hit) if hit is not None else {"frames": None, "wall_s": None, "updates": None})}


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--leader", type=Path, default=None, help="a finished leader run folder")
    p.add_argument("--followers", type=Path, nargs="*", default=[], help="finished follower run folders")
    p.add_argument("--leader-threshold", type=float, default=0.99)
    p.add_argument("--json", type=cli.json_file, default=None)
    p.add_argument("--plot", type=cli.figure_file, default=None, help="PNG of the follower runs' validation curves")
    args = p.parse_args(argv)
    rows = []
    if args.leader:
        rows.append({"learner": "leader", **leader_time_to_success(args.leader, args.leader_threshold)})
    for run in args.followers:
        for sustained in (False, True):
            rows.append({"learner": "followers", **followers_time_to_success(run, sustained)})
    fmt = lambda v, f: "never" if v is None else format(v, f)  # noqa: E731
    print(f"{'learner':10s} {'run':18s} {'wall s':>8s} {'frames':>9s} {'updates':>8s} {'evals':>5s} {'best':>7s}  criterion")
    for r in rows:
        print(f"{r['learner']:10s} {r['run']:18s} {fmt(r['wall_s'], '8.1f'):>8s} {fmt(r['frames'], '9d'):>9s} "
              f"{fmt(r['updates'], '8.0f'):>8s} {r['evals']:5d} {r['best']:7.3f}  {r['criterion']}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=2))
    if args.plot and args.followers:
        from hhypidrl.plotting.followers import fig_runs_validation
        fig_runs_validation(args.followers, args.plot)
    return rows


if __name__ == "__main__":
    main()
