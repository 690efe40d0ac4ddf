"""Team vs list follower learners over training seeds, from finished runs' logs (trains nothing; issue 15).

    python benchmarks/learner_curves.py --team runs/tm_s0 runs/tm_s1 runs/tm_s2 --list runs/ls_s0 runs/ls_s1 \
        runs/ls_s2 --json docs/results/performance/learner_curves.json --plot docs/figures/team_vs_list_seeds.png

Per learner: validation AvgPosErr at every logged evaluation (the runs must share their evaluation frames), the
final test (``final_eval.json``, training formation) and the time to sustained success over FF + PD
(``time_to_success.py``'s rule). "Statistically the same" is tested as the difference of the two learners' means
over seeds with a 95 % Welch interval, at every evaluation and on the test: the share of evaluations whose
interval holds 0 is reported. The plot: mean and min–max band per learner against frames, and each run against
its trainer wall time.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib
import torch

from hhypidrl import cli
from hhypidrl.runs import read_scalar
from hhypidrl.stats import mean_ci, welch_difference

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from time_to_success import followers_time_to_success  # noqa: E402


def run_record(run: Path) -> dict:
    frames, err = read_scalar(run, "eval/avg_pos_err")
    _, wall = read_scalar(run, "eval/wall_s")
    base_frames, base = read_scalar(run, "eval/ff_pd_avg_pos_err")
    if not frames:
        raise SystemExit(f"error: no eval/avg_pos_err log under {run}")
    final = json.loads((run / "final_eval.json").read_text())
    cfg = json.loads((run / "config.json").read_text())
    name = cfg["env"]["formation"]["name"]
    test = final[name]
    return {"run": str(run), "learner": cfg["train"].get("learner", "list"), "seed": cfg.get("seed"),
            "frames": frames, "val_avg_pos_err": err, "wall_s": wall, "ff_pd_val": dict(zip(base_frames, base)),
            "train_wall_s": final["train_wall_s"], "updates": final["updates"],
            "test_avg_pos_err": test["hm-drl"]["avg_pos_err"], "test_avg_dist_err": test["hm-drl"]["avg_dist_err"],
            "test_success": test["hm-drl"]["success_rate"], "test_ff_pd_avg_pos_err": test["ff+pd"]["avg_pos_err"],
            "sustained": followers_time_to_success(run, sustained=True)}


def compare(team: list[dict], lst: list[dict]) -> dict:
    frames = team[0]["frames"]
    if any(r["frames"] != frames for r in team + lst):
        raise SystemExit("error: the runs do not share their evaluation frames (same preset and budget needed)")
    per_eval = []
    for i, f in enumerate(frames):
        d, h = welch_difference([r["val_avg_pos_err"][i] for r in team], [r["val_avg_pos_err"][i] for r in lst])
        per_eval.append({"frames": f, "team_minus_list": d, "ci95": h, "holds_zero": abs(d) <= h})
    out = {"per_eval": per_eval, "share_of_evals_holding_zero": sum(e["holds_zero"] for e in per_eval) / len(frames)}
    for key in ("test_avg_pos_err", "test_avg_dist_err", "train_wall_s"):
        out[key] = {"team": mean_ci([r[key] for r in team], dist="t"), "list": mean_ci([r[key] for r in lst], dist="t"),
                    "team_minus_list": welch_difference([r[key] for r in team], [r[key] for r in lst])}
    sus = {k: [r["sustained"]["wall_s"] for r in runs] for k, runs in (("team", team), ("list", lst))}
    out["sustained_wall_s"] = sus
    return out


def plot(team: list[dict], lst: list[dict], path: Path) -> Path:
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), sharey=True)
    for runs, colour, label in ((team, "C0", "team"), (lst, "C1", "list")):
        f = torch.tensor(runs[0]["frames"])
        y = torch.tensor([r["val_avg_pos_err"] for r in runs])
        axes[0].fill_between(f, y.min(0).values, y.max(0).values, color=colour, alpha=0.25)
        axes[0].plot(f, y.mean(0), color=colour, label=f"{label}: mean of {len(runs)} seeds, min–max band")
        for r in runs:
            axes[1].plot(r["wall_s"][:len(r["val_avg_pos_err"])], r["val_avg_pos_err"], color=colour, marker=".",
                         lw=1, label=f"{label} seed {r['seed']}")
    base = team[0]["ff_pd_val"]
    axes[0].plot(list(base), list(base.values()), ls="--", color="k", label="FF + PD")
    axes[1].axhline(list(base.values())[-1], ls="--", color="k")
    for ax, xlabel in zip(axes, ("env frames", "trainer wall time [s]")):
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("validation AvgPosErr [m]")
    axes[0].legend(fontsize=7)
    axes[1].legend(fontsize=6, ncol=2)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--team", type=Path, nargs="+", required=True, help="finished team-learner run folders")
    p.add_argument("--list", type=Path, nargs="+", required=True, help="finished list-learner run folders")
    p.add_argument("--json", type=cli.json_file, default=None)
    p.add_argument("--plot", type=cli.figure_file, default=None)
    args = p.parse_args(argv)
    team, lst = [run_record(r) for r in args.team], [run_record(r) for r in args.list]
    result = {"team": team, "list": lst, "comparison": compare(team, lst)}
    c = result["comparison"]
    print(f"validation evaluations whose team − list interval holds 0: {100 * c['share_of_evals_holding_zero']:.0f} %")
    for key in ("test_avg_pos_err", "test_avg_dist_err", "train_wall_s"):
        (mt, ht), (ml, hl), (d, h) = c[key]["team"], c[key]["list"], c[key]["team_minus_list"]
        print(f"{key:18s} team {mt:.4f} ± {ht:.4f}, list {ml:.4f} ± {hl:.4f}, team − list {d:+.4f} ± {h:.4f}")
    print(f"wall s to sustained success: team {c['sustained_wall_s']['team']}, list {c['sustained_wall_s']['list']}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2))
    if args.plot:
        plot(team, lst, args.plot)
    return result


if __name__ == "__main__":
    main()
