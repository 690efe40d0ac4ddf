"""Leader figures: paper Fig. 4 (trajectories during training), Fig. 5 (episode reward), Fig. 6
(steps), Fig. 7 (success rate), and the evaluation curves of a run."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from . import save_figure  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from ..runs import read_scalar  # noqa: E402


def moving_average(x, window: int = 100) -> np.ndarray:
    """Trailing mean over up to ``window`` values (shorter at the start)."""
    x = np.asarray(x, dtype=float)
    c = np.cumsum(np.insert(x, 0, 0.0))
    n = np.minimum(np.arange(1, len(x) + 1), window)
    return (c[1:] - c[np.arange(1, len(x) + 1) - n]) / n


def _save(fig, path) -> Path:
    return save_figure(fig, path)


def plot_paths(ax, paths: list[dict], world=(20.0, 20.0), target_radius: float = 0.5) -> None:
    """Draw leader paths (dicts with ``pose [T, 3]``, ``target [2]``, ``success``) on one axis."""
    for i, p in enumerate(paths):
        pose, target = np.asarray(p["pose"]), np.asarray(p["target"])
        line, = ax.plot(pose[:, 0], pose[:, 1], lw=1.5, ls="-" if p.get("success", True) else "--")
        ax.plot(*pose[0, :2], "o", color=line.get_color(), ms=5)
        ax.add_patch(Circle(target, target_radius, fill=False, color=line.get_color(), lw=1.2))
        ax.plot(*target, "x", color=line.get_color(), ms=6)
    ax.set_xlim(0, world[0])
    ax.set_ylim(0, world[1])
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)


def fig_training_trajectories(evals: list[dict], path, world=(20.0, 20.0)) -> Path:
    """Fig. 4: the deterministic policy's paths at four points of training (spread over the evaluations)."""
    picks = sorted({round(f * (len(evals) - 1)) for f in (0.1, 0.35, 0.65, 1.0)}) if len(evals) > 1 else [0]
    fig, axes = plt.subplots(1, len(picks), figsize=(4 * len(picks), 4), squeeze=False)
    for ax, k in zip(axes[0], picks):
        e = evals[k]
        plot_paths(ax, e["paths"], world)
        ax.set_title(f"episode {e['episodes']} ({e['frames']} frames)\n"
                     f"eval success {100 * e['summary']['success_rate']:.1f} %", fontsize=9)
    fig.suptitle("Leader trajectories during training (o start, x target, dashed = failed)")
    return _save(fig, path)


def _episode_series(run_dir, name):
    steps, values = read_scalar(run_dir, f"episode/{name}")
    return np.asarray(steps), np.asarray(values)


def _series_with_average(ep, values, label: str, ylabel: str, path) -> Path:
    """One training series per episode with its 100-episode moving average (paper Figs. 5 and 6)."""
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(ep, values, color="tab:blue", lw=0.5, alpha=0.6, label=label)
    ax.plot(ep, moving_average(values), color="tab:red", lw=1.5, label="100-episode average")
    ax.set_xlabel("training episode")
    ax.set_ylabel(ylabel)
    ax.legend()
    ax.grid(alpha=0.3)
    return _save(fig, path)


def fig_episode_reward(run_dir, path) -> Path:
    """Fig. 5: episode reward with its 100-episode moving average."""
    ep, r = _episode_series(run_dir, "reward")
    return _series_with_average(ep, r, "episode reward", "reward", path)


def fig_episode_steps(run_dir, path) -> Path:
    """Fig. 6: steps to reach the target (successful episodes), with a 100-episode average."""
    ep, s = _episode_series(run_dir, "steps")
    ok = _episode_series(run_dir, "success")[1].astype(bool)
    return _series_with_average(ep[ok], s[ok], "steps (reached)", "steps to target", path)


def fig_success_rate(run_dir, path) -> Path:
    """Fig. 7: cumulative and sliding (100-episode) success rate over training episodes."""
    ep, ok = _episode_series(run_dir, "success")
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(ep, np.cumsum(ok) / np.maximum(ep, 1), color="tab:blue", label="cumulative")
    ax.plot(ep, moving_average(ok), color="tab:red", label="100-episode sliding")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("training episode")
    ax.set_ylabel("success rate")
    ax.legend()
    ax.grid(alpha=0.3)
    return _save(fig, path)


def fig_eval_curves(runs: dict[str, Path], path, x: str = "updates") -> Path:
    """Deterministic evaluation success, steps and reward of one or more runs against ``x``:
    ``"updates"`` (gradient steps: a machine-independent clock), ``"frames"`` or ``"wall"`` (minutes)."""
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.6))
    for label, run_dir in runs.items():
        frames, upd = read_scalar(run_dir, "eval/updates")
        xs = {"updates": np.asarray(upd), "frames": np.asarray(frames),
              "wall": np.asarray(read_scalar(run_dir, "eval/wall_s")[1]) / 60}[x]
        for ax, key in zip(axes, ("success_rate", "avg_steps", "avg_reward")):
            _, v = read_scalar(run_dir, f"eval/{key}")
            ax.plot(xs[:len(v)], v, marker=".", ms=3, lw=1, label=label)
    xlabel = {"updates": "gradient updates", "frames": "env frames", "wall": "wall time [min]"}[x]
    for ax, title in zip(axes, ("evaluation success rate", "evaluation steps per episode", "evaluation episode reward")):
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
    axes[0].set_ylim(-0.02, 1.02)
    rewards = np.concatenate([np.asarray(read_scalar(d, "eval/avg_reward")[1][1:]) for d in runs.values()] or [[0.0]])
    if rewards.size:
        lo, hi = np.percentile(rewards, [2, 100])
        axes[2].set_ylim(lo - 0.1 * (hi - lo + 1), hi + 0.1 * (hi - lo + 1))
    axes[2].set_title("evaluation episode reward (each run's own reward)", fontsize=10)
    axes[0].legend(fontsize=8)
    return _save(fig, path)


def leader_run_figures(run_dir, evals: list[dict], world=(20.0, 20.0)) -> list[Path]:
    """All leader figures of one run into ``run_dir/figures``."""
    fig_dir = Path(run_dir) / "figures"
    out = [fig_episode_reward(run_dir, fig_dir / "fig5_episode_reward.png"),
           fig_episode_steps(run_dir, fig_dir / "fig6_steps.png"),
           fig_success_rate(run_dir, fig_dir / "fig7_success_rate.png"),
           fig_eval_curves({"this run": Path(run_dir)}, fig_dir / "eval_curves.png")]
    if evals:
        out.append(fig_training_trajectories(evals, fig_dir / "fig4_trajectories.png", world))
    return out


def fig_test_trajectories(rollout, stats: dict, path, n: int = 12, world=(20.0, 20.0)) -> Path:
    """Paths of the first ``n`` test episodes of an evaluation rollout."""
    paths = []
    for i in range(min(n, rollout.shape[0])):
        t = int(stats["steps"][i])
        pose = np.concatenate([rollout["pose"][i, :1].cpu().numpy(), rollout["next", "pose"][i, :t].cpu().numpy()])
        paths.append({"pose": pose, "target": rollout["target"][i, 0].cpu().numpy(), "success": bool(stats["success"][i])})
    fig, ax = plt.subplots(figsize=(6, 6))
    plot_paths(ax, paths, world)
    ax.set_title(f"Leader test episodes (first {len(paths)}; dashed = failed)")
    return _save(fig, path)


def fig_relaxed_steps(psi0, learned, success, relaxed: dict, path, title: str = "") -> Path:
    """Per test episode, steps against the start's heading off the line of sight ``|psi_0|`` [deg]: the leader's
    (successful episodes) and each relaxation's (``relaxed``: label -> steps ``[B]``,
    :mod:`hhypidrl.leader_relaxation`); right, the leader's steps against each relaxation's, paired."""
    deg = np.degrees(np.abs(np.asarray(psi0)))
    learned, ok = np.asarray(learned), np.asarray(success, dtype=bool)
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    a.scatter(deg[ok], learned[ok], s=5, c="k", alpha=0.5, label="leader (successful episodes)")
    top = learned[ok].max() if ok.any() else 1.0
    for (label, steps), colour in zip(relaxed.items(), ("tab:blue", "tab:orange", "tab:green")):
        steps = np.asarray(steps)
        a.scatter(deg, steps, s=5, alpha=0.5, color=colour, label=f"relaxation: {label}")
        b.scatter(steps[ok], learned[ok], s=5, alpha=0.5, color=colour, label=label)
        if np.isfinite(steps).any():
            top = max(top, steps[np.isfinite(steps)].max())
    b.plot([0, top], [0, top], "k--", lw=1, label="equal")
    a.set(xlabel="|psi_0| [deg]", ylabel="steps to the target", title=title)
    b.set(xlabel="relaxation's steps", ylabel="leader's steps", title="paired, successful episodes")
    a.legend(fontsize=8, markerscale=3)
    b.legend(fontsize=8, markerscale=3)
    return _save(fig, path)


def fig_min_time_steps(bearing0, learned, learned_ok, min_time, min_time_ok, estimate, path, title: str = "") -> Path:
    """Per test episode, steps against the start's bearing to the target ``|beta_0|`` [deg]: the learned leader's
    and the min-time leader's (successful episodes), and the min-time table's estimate; right, the two leaders'
    steps paired on the episodes both finish."""
    deg = np.degrees(np.abs(np.angle(np.exp(1j * np.asarray(bearing0)))))
    learned, min_time = np.asarray(learned), np.asarray(min_time)
    lo, mo = np.asarray(learned_ok, dtype=bool), np.asarray(min_time_ok, dtype=bool)
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    a.scatter(deg[lo], learned[lo], s=5, c="k", alpha=0.5, label="learned leader")
    a.scatter(deg[mo], min_time[mo], s=5, c="tab:blue", alpha=0.5, label="min-time leader")
    a.scatter(deg, np.asarray(estimate), s=5, c="tab:orange", alpha=0.4, label="table's estimate")
    both = lo & mo
    top = max(learned[both].max(), min_time[both].max()) if both.any() else 1.0
    b.scatter(min_time[both], learned[both], s=5, c="k", alpha=0.5)
    b.plot([0, top], [0, top], "k--", lw=1, label="equal")
    a.set(xlabel="|bearing to the target at the start| [deg]", ylabel="steps to the target", title=title)
    b.set(xlabel="min-time leader's steps", ylabel="learned leader's steps", title="paired, both successful")
    a.legend(fontsize=8, markerscale=3)
    b.legend(fontsize=8)
    return _save(fig, path)


def fig_shielded_paths(free: list[dict], shielded: list[dict], path, world=(20.0, 20.0), title: str = "") -> Path:
    """The same episodes twice (dicts of :func:`plot_paths`): left as the unshielded leader drives them, right with
    its wall shield."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.4))
    for ax, paths, name in ((axes[0], free, "without the wall shield"), (axes[1], shielded, "with the wall shield")):
        plot_paths(ax, paths, world)
        done = sum(bool(p.get("success", True)) for p in paths)
        ax.set_title(f"{name}: {done} of {len(paths)} reach the target", fontsize=10)
    fig.suptitle(title + " (dashed: failed; o start, x target)", fontsize=10)
    return _save(fig, path)


def fig_margin_tradeoff(points: list[dict], path, step_target: float | None = None, err_target: float | None = None,
                        title: str = "") -> Path:
    """What a faster leader costs its followers: per leader (``points``: ``label``, ``steps``, ``steps_ci`` and
    AvgPosErr ``ff``, ``hm``, ``floor`` with ``*_ci``), the followers' AvgPosErr against the leader's mean steps,
    for FF + sqrt, HM-DRL and the certified floor, with the targets as dashed lines."""
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    steps = np.array([p["steps"] for p in points])
    order = np.argsort(steps)
    for key, name, style in (("ff", "FF + sqrt", "o-"), ("hm", "HM-DRL", "s-"), ("floor", "certified floor", "^--")):
        ax.errorbar(steps[order], [points[i][key] for i in order], yerr=[points[i][key + "_ci"] for i in order],
                    xerr=[points[i]["steps_ci"] for i in order], fmt=style, capsize=3, label=name)
    for p in points:
        ax.annotate(p["label"], (p["steps"], p["ff"]), textcoords="offset points", xytext=(4, 6), fontsize=8)
    if step_target is not None:
        ax.axvline(step_target, color="gray", ls=":", label=f"steps target {step_target:g}")
    if err_target is not None:
        ax.axhline(err_target, color="gray", ls="-.", label=f"HM-DRL target {err_target:g} m")
    ax.set(xlabel="leader's mean steps to the target (1 000 test episodes)",
           ylabel="AvgPosErr [m] (200 test episodes)", title=title)
    ax.legend(fontsize=8)
    return _save(fig, path)
