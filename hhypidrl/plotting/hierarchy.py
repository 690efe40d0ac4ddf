"""The hierarchy's figures: the leader's mission time against the formation's error over κ (issue 12), and the
formation's error against the followers' acceleration limit (issue 19)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from . import log_error_axes, save_figure  # noqa: E402

FAMILY_COLORS = {"paper leader + limit": "tab:blue", "formation-aware": "tab:orange"}
CONTROLLERS = {"ff_pd": ("FF + PD (intent)", "o", "-"), "hm_drl": ("HM-DRL (formation-aware residual)", "s", "--")}


def _xy(point: dict, controller: str):
    res = point.get(controller)
    return (res["avg_pos_err"], point["leader_mean_steps"]) if res and point["leader_mean_steps"] is not None else None


def _floor(ax, point: dict, labelled: list) -> None:
    """The certified floor at the point's height, joined by a dotted line to the point's controllers."""
    floor = point.get("floor")
    xs = [xy[0] for c in CONTROLLERS if (xy := _xy(point, c))]
    if not floor or not xs or floor["lower"] <= 0:        # a log axis cannot show a bound <= 0
        return
    y = point["leader_mean_steps"]
    ax.plot([floor["lower"], max(xs)], [y, y], ":", color="grey", lw=0.8, zorder=1)
    ax.plot(floor["lower"], y, "|", color="grey", ms=9, mew=1.5, zorder=2,
            label=None if labelled else "certified floor (any controller limited to v_f,max)")
    labelled.append(True)


def fig_kappa_pareto(points: list[dict], references: list[dict], path, formations: list[str]) -> Path:
    """One panel per formation: x = AvgPosErr [m] (log), y = leader mean steps of its successful episodes.

    ``points`` (``recipes/kappa_pareto.py``): dicts with ``formation``, ``family`` (a key of
    :data:`FAMILY_COLORS`, or ``"shipped pair"``), ``kappa``, ``leader_mean_steps``, ``ff_pd`` and ``hm_drl``
    (each ``None`` or with ``avg_pos_err``) and ``floor`` (``None`` or with ``lower``). A family's points are
    joined over κ per controller and annotated with κ. ``references``: ``formation``, ``avg_pos_err``,
    ``leader_mean_steps``, ``label``, marked with a star.
    """
    fig, axes = plt.subplots(1, len(formations), figsize=(6.5 * len(formations), 5.2), squeeze=False)
    for ax, formation in zip(axes[0], formations):
        mine = [p for p in points if p["formation"] == formation]
        floor_labelled: list = []
        for p in mine:
            _floor(ax, p, floor_labelled)
        for family, color in FAMILY_COLORS.items():
            series = sorted((p for p in mine if p["family"] == family), key=lambda p: p["kappa"])
            for key, (name, marker, ls) in CONTROLLERS.items():
                pts = [(xy, p["kappa"]) for p in series if (xy := _xy(p, key))]
                if not pts:
                    continue
                ax.plot([xy[0] for xy, _ in pts], [xy[1] for xy, _ in pts], ls=ls, marker=marker, color=color,
                        mfc=color if key == "ff_pd" else "white", ms=6, label=f"{family}, {name}", zorder=3)
            for p in series:                              # one κ label per point, right of its controllers
                xs = [xy[0] for c in CONTROLLERS if (xy := _xy(p, c))]
                if xs:
                    ax.annotate(f"κ={p['kappa']:g}", (max(xs), p["leader_mean_steps"]), textcoords="offset points",
                                xytext=(6, -3), fontsize=7, color=color)
        pair = (("ff_pd", "D", "FF + PD, backward FF"), ("hm_drl", "P", "HM-DRL, followers_triangle.pt"))
        for p in (p for p in mine if p["family"] == "shipped pair"):
            for key, marker, name in pair:
                if xy := _xy(p, key):
                    ax.plot(*xy, marker=marker, color="black", ls="", ms=8, zorder=4,
                            label=f"shipped pair: paper leader, no limit, {name}")
        for r in (r for r in references if r["formation"] == formation):
            ax.plot(r["avg_pos_err"], r["leader_mean_steps"], marker="*", color="red", mec="k", ms=14, ls="",
                    zorder=5, label=r["label"])
        ax.set_xscale("log")
        ax.set_xlabel("formation AvgPosErr [m]")
        ax.set_ylabel("leader mean steps (successful episodes)")
        ax.set_title(formation)
        ax.grid(True, which="both", alpha=0.3)
    handles = {}
    for ax in axes[0]:
        for h, label in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(label, h)
    fig.legend(handles.values(), handles.keys(), loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=2, fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path, dpi=120)


HIERARCHY_COLORS = {"paper": "tab:blue", "formation-aware": "tab:orange", "accel-aware": "tab:green"}


def fig_accel_sweep(rows: list[dict], path, formations: list[str]) -> Path:
    """One panel per formation: AvgPosErr [m] (log) against the followers' acceleration limit ``a_f`` (``None`` =
    unlimited, drawn leftmost), one line per hierarchy (colour) and controller (FF + PD filled, HM-DRL open).

    ``rows`` (``recipes/compare_hierarchies.py --accel-sweep``): dicts with ``formation``, ``hierarchy``,
    ``controller`` (``ff+pd``, ``hm-drl``), ``follower_accel`` and ``avg_pos_err``; optional ``floor`` rows
    (``controller = "floor"``) are drawn as grey crosses."""
    fig, axes = plt.subplots(1, len(formations), figsize=(6.2 * len(formations), 4.8), squeeze=False)
    limits = sorted({r["follower_accel"] for r in rows if r["follower_accel"] is not None}, reverse=True)
    xs = {None: 0, **{a: k + 1 for k, a in enumerate(limits)}}
    for ax, formation in zip(axes[0], formations):
        mine = [r for r in rows if r["formation"] == formation]
        for h, color in HIERARCHY_COLORS.items():
            for c, marker, ls in (("ff+pd", "o", "-"), ("hm-drl", "s", "--")):
                pts = sorted(((xs[r["follower_accel"]], r["avg_pos_err"]) for r in mine
                              if r["hierarchy"] == h and r["controller"] == c), key=lambda p: p[0])
                if pts:
                    ax.plot(*zip(*pts), ls=ls, marker=marker, color=color, mfc=color if c == "ff+pd" else "white",
                            label=f"{h}: {'FF + PD' if c == 'ff+pd' else 'HM-DRL'}")
        floors = sorted((xs[r["follower_accel"]], r["avg_pos_err"]) for r in mine if r["controller"] == "floor")
        if floors:
            ax.plot(*zip(*floors), "x", color="grey", ms=9, mew=2, ls="", label="certified floor (accel-aware leader)")
        ax.set_xticks(list(xs.values()), ["∞" if a is None else f"{a:g}" for a in xs])
        log_error_axes(ax, "followers' acceleration limit a_f [m/s²]", formation)
    axes[0][-1].legend(fontsize=7, loc="best")
    fig.tight_layout()
    return save_figure(fig, path, dpi=120)
