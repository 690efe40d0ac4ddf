"""Follower-training figures: paper Fig. 8 (formation trajectories during training), Fig. 9
(per-follower episode reward), Fig. 10 (formation error per episode) and evaluation curves."""
from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402

from ..runs import read_scalar  # noqa: E402
from .formation import draw_formation  # noqa: E402
from .leader import _save, moving_average  # noqa: E402


def fig_formation_training(evals: list[dict], path, world=(20.0, 20.0)) -> Path:
    """Fig. 8: the first evaluation episode at four points of training."""
    picks = sorted({round(f * (len(evals) - 1)) for f in (0.0, 0.33, 0.67, 1.0)}) if len(evals) > 1 else [0]
    fig, axes = plt.subplots(1, len(picks), figsize=(4.5 * len(picks), 4.5), squeeze=False)
    for ax, k in zip(axes[0], picks):
        e = evals[k]
        draw_formation(ax, e["trajectory"], world_size=world)
        s = e["summary"]
        ax.set_title(f"{e['updates']} updates: AvgPosErr {s['avg_pos_err']:.3f} m\n"
                     f"(FF+PD {s['ff_pd_avg_pos_err']:.3f} m), success {100 * s['success_rate']:.0f} %", fontsize=9)
    axes[0][0].legend(fontsize=7, loc="best")
    fig.suptitle("Formation during training (first evaluation episode)")
    return _save(fig, path)


def fig_follower_rewards(run_dir, path, n_followers: int) -> Path:
    """Fig. 9: each follower's episode reward with its 100-episode moving average."""
    fig, axes = plt.subplots(1, n_followers, figsize=(4.5 * n_followers, 3.4), squeeze=False, sharey=True)
    for i, ax in enumerate(axes[0]):
        ep, r = (np.asarray(a) for a in read_scalar(run_dir, f"episode/reward_f{i}"))
        ax.plot(ep, r, lw=0.5, alpha=0.5, color="tab:blue", label="episode reward")
        ax.plot(ep, moving_average(r), lw=1.5, color="tab:red", label="100-episode average")
        ax.set_title(f"follower F{i}", fontsize=10)
        ax.set_xlabel("training episode")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("reward")
    axes[0][0].legend(fontsize=8)
    return _save(fig, path)


def fig_formation_error(run_dir, path) -> Path:
    """Fig. 10: formation mean position and spacing error per training episode, with averages."""
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for key, color, label in (("avg_pos_err", "tab:blue", "position error"), ("avg_dist_err", "tab:green", "spacing error")):
        ep, v = (np.asarray(a) for a in read_scalar(run_dir, f"episode/{key}"))
        ax.plot(ep, v, lw=0.5, alpha=0.4, color=color)
        ax.plot(ep, moving_average(v), lw=1.5, color=color, label=f"{label} (100-episode average)")
    ax.set_yscale("log")
    ax.set_xlabel("training episode")
    ax.set_ylabel("mean error per episode [m]")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    return _save(fig, path)


def fig_follower_eval_curves(run_dir, path) -> Path:
    """Evaluation AvgPosErr / AvgDistErr of the residual against the FF + PD baseline."""
    _, upd = read_scalar(run_dir, "eval/updates")
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.5))
    for ax, key in zip(axes, ("avg_pos_err", "avg_dist_err")):
        _, v = read_scalar(run_dir, f"eval/{key}")
        _, base = read_scalar(run_dir, f"eval/ff_pd_{key}")
        ax.plot(upd[:len(v)], v, marker=".", label="HM-DRL (FF + PD + residual)")
        ax.plot(upd[:len(base)], base, ls="--", color="k", label="FF + PD (no learning)")
        ax.set_title(f"evaluation {key}", fontsize=10)
        ax.set_xlabel("updates (per follower)")
        ax.set_ylabel("m")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    return _save(fig, path)


def fig_runs_validation(run_dirs: list, path) -> Path:
    """Validation AvgPosErr of several follower runs against env frames and against the trainer's wall time,
    with the FF + PD baseline of the same validation episodes (to compare learners or seeds)."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), sharey=True)
    for run in map(Path, run_dirs):
        frames, err = read_scalar(run, "eval/avg_pos_err")
        _, wall = read_scalar(run, "eval/wall_s")
        config = run / "config.json"
        learner = json.loads(config.read_text())["train"].get("learner", "list") if config.exists() else "?"
        style = {"ls": "-" if learner == "team" else ":", "marker": "."}
        axes[0].plot(frames, err, label=f"{run.name} ({learner})", **style)
        axes[1].plot(wall[:len(err)], err, **style)
    base_frames, base = read_scalar(Path(run_dirs[0]), "eval/ff_pd_avg_pos_err")
    axes[0].plot(base_frames, base, ls="--", color="k", label="FF + PD")
    axes[1].axhline(base[-1], ls="--", color="k")
    for ax, xlabel in zip(axes, ("env frames", "trainer wall time [s]")):
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("validation AvgPosErr [m]")
    axes[0].legend(fontsize=7)
    return _save(fig, path)


def follower_run_figures(run_dir, evals: list[dict], n_followers: int) -> list[Path]:
    fig_dir = Path(run_dir) / "figures"
    out = [fig_follower_rewards(run_dir, fig_dir / "fig9_follower_rewards.png", n_followers),
           fig_formation_error(run_dir, fig_dir / "fig10_formation_error.png"),
           fig_follower_eval_curves(run_dir, fig_dir / "eval_curves.png")]
    if evals:
        out.append(fig_formation_training(evals, fig_dir / "fig8_formation_training.png"))
    return out


def fig_preview_horizon(rows: list[dict], path, err_target: float | None = None) -> Path:
    """What previewing the leader's plan is worth: per formation (``rows`` of ``recipes/tracking_bound.py`` with
    ``receding``), the receding-horizon follower's AvgPosErr against its preview ``H`` [steps], beside the certified
    floor under the acceleration limit on the same episodes."""
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for r in rows:
        q = sorted(r["receding"], key=lambda x: x["horizon"])
        line = ax.errorbar([x["horizon"] for x in q], [x["avg_pos_err"] for x in q],
                           yerr=[x["avg_pos_err_ci95"] for x in q], fmt="o-", capsize=3,
                           label=f"{r['formation']}: previewing H steps (+ {q[0]['extrapolate']} extrapolated)")
        ax.axhline(r["accel_upper"], color=line[0].get_color(), ls="--", label=f"{r['formation']}: certified floor")
    if err_target is not None:
        ax.axhline(err_target, color="gray", ls="-.", label=f"target {err_target:g} m")
    ax.set_xscale("log")
    ticks = sorted({q["horizon"] for r in rows for q in r["receding"]})
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xticks(ticks, [str(h) for h in ticks])
    ax.set(xlabel="preview H [steps of the leader's plan]", ylabel="AvgPosErr [m] (collisions off)",
           title="A follower re-solving the floor's problem over its preview")
    ax.legend(fontsize=8)
    return _save(fig, path)
