"""What a faster leader costs its followers: the trade-off of the acceleration limit's design margins (issue 19).

    python recipes/margin_tradeoff.py --formation triangle --step-target 75 --err-target 0.08 \\
        --point "0.9 / 0.5" LEADER.json FOLLOWERS.json BOUND.json --point "1 / 1" ... --json out.json --figure out.png

Each ``--point`` is one leader: a label, its ``min_time_leader.py --json`` (steps over its test episodes), an
``evaluate_followers.py --controller hm-drl --paired --json`` behind it (HM-DRL and FF + sqrt) and the
``tracking_bound.py --out`` ``bound.json`` behind it (the certified floor under the acceleration limit). The files
are read as JSON and checked to be about ``--formation`` and the same leader table; the figure plots the followers'
AvgPosErr against the leader's steps.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from hhypidrl import cli
from hhypidrl.plotting.leader import fig_margin_tradeoff
from hhypidrl.runs import write_json


def _read(path: str, what: str) -> dict:
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise SystemExit(f"error: --point {path}: not a readable {what} JSON ({type(e).__name__})")
    if not isinstance(data, dict):
        raise SystemExit(f"error: --point {path}: not a {what} JSON (an object)")
    return data


def point(label: str, leader_file: str, followers_file: str, bound_file: str, formation: str) -> dict:
    """One leader's row: its steps and the followers' AvgPosErr behind it, from the three recipes' JSONs."""
    leader = _read(leader_file, "min_time_leader.py")
    followers, bound = _read(followers_file, "evaluate_followers.py"), _read(bound_file, "tracking_bound.py bound")
    try:
        mt, row = leader["min_time_leader"], bound["rows"][0]
        got = {"leader": leader["formation"], "followers": followers["formation"], "bound": row["formation"]}
        tables = {followers["leader_table"], row["leader_table"], leader["table"]["file"]}
        out = {"label": label, "steps": mt["avg_steps"], "steps_ci": mt["avg_steps_ci"],
               "success": mt["success_rate"], "followers_success": followers["success_rate"],
               "hm": followers["avg_pos_err"], "hm_ci": followers["avg_pos_err_ci95"],
               "ff": followers["ff_pd"]["avg_pos_err"], "ff_ci": followers["ff_pd"]["avg_pos_err_ci95"],
               "hm_minus_ff": followers["paired_vs_ff_pd"]["avg_pos_err"],
               "floor": row["accel_lower"], "floor_ci": row["accel_lower_ci95"],
               "follower_accel": leader["follower_accel"], "kappa_accel": leader.get("kappa_accel"),
               "hold_share": leader.get("hold_share"), "table": leader["table"]["file"]}
    except (KeyError, IndexError, TypeError) as e:
        raise SystemExit(f"error: --point {label}: a file lacks {e} (give min_time_leader.py --json, "
                         "evaluate_followers.py --paired --json and tracking_bound.py's bound.json)")
    if set(got.values()) != {formation}:
        raise SystemExit(f"error: --point {label}: the files are about {got}, not --formation {formation}")
    if len(tables) != 1:
        raise SystemExit(f"error: --point {label}: the files are behind different leader tables "
                         f"{sorted(map(str, tables))}")
    return out


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--formation", required=True)
    p.add_argument("--point", nargs=4, action="append", required=True,
                   metavar=("LABEL", "LEADER_JSON", "FOLLOWERS_JSON", "BOUND_JSON"),
                   help="one leader: its label on the figure (e.g. its margins, '1 / 0.5') and the three files")
    p.add_argument("--label-name", default="kappa_a / eta", help="what the labels are, for the title")
    p.add_argument("--step-target", type=cli.float_in(0.0, 1e4, lo_open=True), default=None)
    p.add_argument("--err-target", type=cli.float_in(0.0, 10.0, lo_open=True), default=None)
    p.add_argument("--json", type=cli.json_file, default=None)
    p.add_argument("--figure", type=cli.figure_file, default=None)
    args = p.parse_args(argv)
    rows = [point(*pt, args.formation) for pt in args.point]
    if len({r["follower_accel"] for r in rows}) != 1:
        raise SystemExit(f"error: --point: the leaders drive under different follower acceleration limits "
                         f"{sorted({r['follower_accel'] for r in rows})}; compare one limit at a time")
    for r in rows:
        print(f"{r['label']:>10s}: leader {100 * r['success']:.1f} % / {r['steps']:.2f} steps | FF + sqrt "
              f"{r['ff']:.3f} m, HM-DRL {r['hm']:.3f} m ({100 * r['followers_success']:.1f} %), "
              f"floor {r['floor']:.4f} m")
    out = {"formation": args.formation, "step_target": args.step_target, "err_target": args.err_target, "points": rows}
    if args.json:
        write_json(out, args.json)
    if args.figure:
        fig_margin_tradeoff(rows, args.figure, args.step_target, args.err_target,
                            title=f"{args.formation}, a_f = {rows[0]['follower_accel']:g} m/s^2 "
                                  f"(labels: {args.label_name})")
    return out


if __name__ == "__main__":
    cli.run(main)
