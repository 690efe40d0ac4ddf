"""Overlay the evaluation curves (success, steps, reward) of several leader runs.

    python recipes/plot_leader_runs.py paper=runs/long_paper potential=runs/long_potential \\
        --out docs/figures/leader_reward_comparison.png
"""
from __future__ import annotations

import argparse
from pathlib import Path

from hhypidrl import cli
from hhypidrl.plotting.leader import fig_eval_curves


def main(argv=None) -> Path:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", metavar="LABEL=RUN_DIR")
    p.add_argument("--out", type=cli.figure_file, required=True, help="the figure (.png, .pdf or .svg)")
    p.add_argument("--x", choices=("updates", "frames", "wall"), default="updates")
    args = p.parse_args(argv)
    runs = {}
    for item in args.runs:
        label, sep, path = item.partition("=")
        if not sep or not (Path(path) / "logs").exists():
            raise SystemExit(f"error: expected LABEL=RUN_DIR with a logs/ folder, got {item!r}")
        if not label.strip():
            raise SystemExit(f"error: {item!r} has an empty LABEL; write LABEL=RUN_DIR (the label names the curve)")
        if label in runs:
            raise SystemExit(f"error: label {label!r} is given twice ({runs[label]} and {path}); give each run its "
                             "own label")
        runs[label] = Path(path)
    out = fig_eval_curves(runs, args.out, x=args.x)
    print(f"wrote {out}")
    return out


if __name__ == "__main__":
    cli.run(main)                    # a bad input is one "error:" line, exit code 2
