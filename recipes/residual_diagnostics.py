"""Is there a residual that beats FF + PD, and do the trained critics see it? (issue 4 diagnostics)

    python recipes/residual_diagnostics.py --out docs/results/residual_diagnostics
    python recipes/residual_diagnostics.py --critic runs/f1 runs/fL --out docs/results/residual_diagnostics

Part 1 (always), shipped leader, deterministic, nominal: on the test episodes (``--episodes`` from
``--seed``) and on the trainers' validation episodes (100 from seed 12345), for triangle and line:
FF + PD; the learned residual ``--followers`` (default: the shipped one);
FF + PD plus the hand-written :class:`~hhypidrl.follower_eval.DampingResidual`
``a = clip(-c e_dot, -1, 1)`` for each ``--damping c``, and ``a = clip(k e - c e_dot, -1, 1)`` for each
``--linear k:c``; FF + PD with other gains (``--gains kp:kd``); each with its paired difference to FF + PD on the
same test episodes (mean and 95 % interval of the per-episode differences).
Then the per-follower returns (reward summed over the episode, and per reward term) of FF + PD and of
the first damping residual on 100 episodes of seed 7 (triangle): is the reward aligned with AvgPosErr?

Part 2 (``--critic``, run folders of ``recipes/sac_followers_per.py``, triangle):
on the FF + PD states of those 100 episodes, for every follower's twin critics: the mean of
``Q(s, a*) - Q(s, 0)`` with ``a*`` the damping residual, the share of states where it is positive, the
cosine between ``dQ/da`` at ``a = 0`` and ``a*``, and the learned deterministic residual's size and
cosine with ``a*``. Writes ``diagnostics.json`` and ``diagnostics.md`` to ``--out``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from hhypidrl import cli
from hhypidrl.agents.followers import FollowerTeam, load_follower_policy, shipped_followers_path
from hhypidrl.agents.leader import load_leader_policy
from hhypidrl.config import ConfigError, FormationConfig, FormationEnvConfig, LeaderEnvConfig
from hhypidrl.config.follower_sac import FollowerSACConfig
from hhypidrl.envs import FOLLOWER_REWARD_TERMS, make_formation_env
from hhypidrl.follower_eval import DampingResidual, ZeroResidual, evaluate, paired_difference
from hhypidrl.formations import formation_offsets
from hhypidrl.observations import follower_obs_dim
from hhypidrl.rollouts import rollout_first_episodes
from hhypidrl.training.base import committed_checkpoint, trainer_state

VALIDATION = (100, 12345)
PROBE = (100, 7)
GAIN_MAX = 1e6          # ControlConfig's bound on kp and kd (and --damping's on c)


def pair_type(first: str, second: str):
    """An argparse ``type`` for ``FIRST:SECOND``: two finite numbers in ``[0, GAIN_MAX]`` (ControlConfig's range of
    K_p and K_d; a linear residual's k and c add to and take from them), as a ``(float, float)``."""
    number = cli.float_in(0.0, GAIN_MAX)

    def parse(text: str) -> tuple[float, float]:
        parts = text.split(":")
        if len(parts) != 2:
            raise argparse.ArgumentTypeError(f"expected {first}:{second}, two numbers, got {text!r}")
        values = []
        for name, part in zip((first, second), parts):
            try:
                values.append(number(part))
            except argparse.ArgumentTypeError as err:
                raise argparse.ArgumentTypeError(f"{first}:{second} {text!r}: {name} {err}") from None
        return tuple(values)
    parse.__name__ = f"{first}:{second} pair"
    return parse


def existing_file(text: str) -> Path:
    """An argparse ``type``: a path that exists (what it holds is checked by its loader, which names it: a run
    folder, say, is told to pass its best.pt)."""
    path = Path(text)
    if not text.strip():
        raise argparse.ArgumentTypeError("is empty; give a file")
    if not path.exists():
        raise argparse.ArgumentTypeError(f"{text!r} does not exist")
    return path


def check_critic_run(path: Path) -> None:
    """Refuse, in one line naming ``path``, a ``--critic`` folder that is not a checkpointed follower training run of
    3 followers (recipes/sac_followers_per.py; part 2 probes the triangle)."""
    what = "give a follower training run folder of recipes/sac_followers_per.py"
    if not path.is_dir():
        why = ("is a file, not a run folder" if path.exists()
               else "does not exist, so is not a run folder (no config.json)")
        raise ConfigError(f"--critic {path}: {why}; {what}")
    config = path / "config.json"
    if not config.is_file():
        raise ConfigError(f"--critic {path}: not a run folder (no config.json); {what}")
    try:
        saved = json.loads(config.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, OSError) as err:
        raise ConfigError(f"--critic {path}: its config.json is not readable JSON ({err}); {what}") from None
    if not (isinstance(saved, dict) and isinstance(saved.get("train"), dict) and isinstance(saved.get("env"), dict)):
        kind = "a Stable-Baselines3 run (recipes/sb3_leader.py)" if isinstance(saved, dict) and "args" in saved \
            else "not a training run's config.json"
        raise ConfigError(f"--critic {path}: its config.json is {kind}; {what}")
    try:
        env = FormationEnvConfig.from_dict(saved["env"])
        FollowerSACConfig.from_dict(saved["train"])
    except (ConfigError, TypeError, ValueError):
        try:
            LeaderEnvConfig.from_dict(saved["env"])
            kind = "a leader training run (recipes/sac_leader.py)"
        except (ConfigError, TypeError, ValueError):
            kind = "not a follower training run this version reads"
        raise ConfigError(f"--critic {path}: is {kind}; {what}") from None
    followers = len(formation_offsets(env.formation, env.follower))
    if followers != 3:
        raise ConfigError(f"--critic {path}: its run trained {followers} followers (formation "
                          f"{env.formation.name if not env.formation.offsets else 'custom'}); part 2 probes the "
                          "triangle's 3 followers")
    if not (path / "checkpoint.json").exists() and not (path / "last.pt").exists():
        raise ConfigError(f"--critic {path}: holds no checkpoint yet (the run stopped before its first evaluation); "
                          "train it further first")
    committed_checkpoint(path)                   # every file it names, checked against its SHA-256


def _cfg(formation: str, **control) -> FormationEnvConfig:
    cfg = FormationEnvConfig(formation=FormationConfig(name=formation), leader_deterministic=True)
    return cfg.replace(control=cfg.control.replace(**control)) if control else cfg


def controllers(args, learned=None) -> list[tuple[str, dict, object]]:
    """(label, ControlConfig overrides, policy) for every row of part 1 (``learned``: the loaded ``--followers``)."""
    rows = [("FF + PD", {"use_rl": False}, None)]
    if learned is not None:
        rows.append((f"FF + PD + learned residual ({args.followers.name})", learned.residual_fields(), learned))
    rows += [(f"FF + PD + damping residual c = {c:g}", {}, DampingResidual(c)) for c in args.damping]
    for k, c in args.linear:
        rows.append((f"FF + PD + linear residual k = {k:g}, c = {c:g}", {}, DampingResidual(c, k=k)))
    for kp, kd in args.gains:
        rows.append((f"FF + PD, K_p = {kp:g}, K_d = {kd:g}", {"use_rl": False, "kp": kp, "kd": kd}, None))
    return rows


def part1(args, leader, learned=None) -> list[dict]:
    """Every controller on both episode sets, with its paired difference to FF + PD on the test episodes."""
    out = []
    for formation in ("triangle", "line"):
        base = None
        for label, control, policy in controllers(args, learned):
            cfg = _cfg(formation, **control)
            row = {"formation": formation, "controller": label}
            for tag, (n, seed) in (("test", (args.episodes, args.seed)), ("validation", VALIDATION)):
                t0 = time.perf_counter()
                s, _ = evaluate(lambda b: make_formation_env(cfg, num_envs=b, leader_policy=leader), n,
                                policy=policy, seed=seed, keep_episodes=True)
                row[tag] = {k: s[k] for k in ("avg_pos_err", "avg_pos_err_ci95", "avg_dist_err", "success_rate")}
                row[tag]["wall_s"] = time.perf_counter() - t0
                if tag == "test":
                    base = base or s
                    for key in ("avg_pos_err", "avg_dist_err"):
                        row[tag][f"{key}_minus_ff_pd"] = paired_difference(s, base, key)
            out.append(row)
            t = row["test"]
            print(f"{formation:8s} {label:40s} test AvgPosErr {t['avg_pos_err']:.3f} AvgDistErr {t['avg_dist_err']:.3f} "
                  f"success {100 * t['success_rate']:.1f} % | validation {row['validation']['avg_pos_err']:.3f}",
                  flush=True)
    return out


def probe_rollout(leader, policy) -> tuple[TensorDict, torch.Tensor]:
    """The triangle probe episodes under ``policy``: the ``[B, T]`` rollout and its valid-step mask."""
    env = make_formation_env(_cfg("triangle"), num_envs=PROBE[0], leader_policy=leader)
    env.set_seed(PROBE[1])
    policy = policy or ZeroResidual(env.full_action_spec["followers", "action"].shape)
    with torch.no_grad():
        ro = rollout_first_episodes(env, policy, env.base_env.config.world.max_steps, tensordict=env.reset())
    done = ro.get(("next", "done"))[..., 0]
    return ro, ~((done.long().cumsum(-1) - done.long()) > 0)


def returns(ro: TensorDict, valid: torch.Tensor) -> dict:
    """Mean episode return per follower and mean per-episode sum of each reward term (all followers)."""
    mask = valid.unsqueeze(-1).float()
    per_follower = (ro.get(("next", "followers", "reward"))[..., 0] * mask).sum(1).mean(0)
    terms = {k: float((ro.get(("next", "followers", "reward_terms", k))[..., 0] * mask).sum(1).mean())
             for k in FOLLOWER_REWARD_TERMS}
    return {"per_follower": per_follower.tolist(), "terms_per_follower_mean": terms}


def critic_report(path: Path, ro: TensorDict, valid: torch.Tensor, c: float) -> dict:
    """Part 2 for one trainer checkpoint (triangle, 3 followers)."""
    state = trainer_state(path)
    cfg = json.loads((path / "config.json").read_text())["train"]
    team = FollowerTeam(3, follower_obs_dim(3), hidden=cfg.get("hidden", FollowerSACConfig().hidden),
                        critic=cfg.get("critic", FollowerSACConfig().critic), buffer_size=1)
    team.load_state_dict(state["learner"])
    obs = ro.get(("followers", "observation"))[valid]
    a_star = (-c * ro.get(("followers", "error_rate"))[valid]).clamp(-1.0, 1.0)
    followers = []
    for i, agent in enumerate(team.agents):
        o, a1 = obs[:, i], a_star[:, i]
        a0 = torch.zeros_like(a1, requires_grad=True)
        q0, q1 = _twin_q(agent, o, a0), _twin_q(agent, o, a1)
        grad = torch.autograd.grad(q0[0].sum(), a0)[0]
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            a_pi = agent.actor(TensorDict(observation=o, batch_size=[o.shape[0]])).get("action")
        gap = (q1 - q0).detach()
        followers.append({
            "dq_mean": gap.mean(-1).tolist(), "dq_positive_share": (gap > 0).float().mean(-1).tolist(),
            "q_std_over_states": q0.detach().std(-1).tolist(),
            "cos_grad_astar": float(torch.nn.functional.cosine_similarity(grad, a1, dim=-1).mean()),
            "abs_a_pi": float(a_pi.norm(dim=-1).mean()), "abs_a_star": float(a1.norm(dim=-1).mean()),
            "cos_api_astar": float(torch.nn.functional.cosine_similarity(a_pi, a1, dim=-1).mean())})
    return {"checkpoint": str(path), "updates": state["updates"], "states": int(obs.shape[0]), "followers": followers}


def _twin_q(agent, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """``[2, M]`` values of both critics of a TorchRL ``SACLoss``."""
    loss, outs = agent.loss, []
    for k in range(2):
        with loss.qvalue_network_params[k].to_module(loss.qvalue_network):
            td = loss.qvalue_network(TensorDict(observation=obs, action=action, batch_size=[obs.shape[0]]))
        outs.append(td.get("state_action_value")[..., 0])
    return torch.stack(outs)


def markdown(report: dict) -> str:
    lines = [f"Command: `{report['command']}` ({report['wall_s']:.0f} s, {report['threads']} thread). Shipped leader, "
             "deterministic; nominal conditions.", "",
             f"| formation | controller | test AvgPosErr [m] ({report['episodes']} eps, seed {report['seed']}) | "
             "− FF + PD, paired [m] | test AvgDistErr [m] | − FF + PD, paired [m] | test success [%] | "
             "validation AvgPosErr [m] (100 eps, seed 12345) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in report["controllers"]:
        t, v = r["test"], r["validation"]
        dp, dd = t["avg_pos_err_minus_ff_pd"], t["avg_dist_err_minus_ff_pd"]
        lines.append(f"| {r['formation']} | {r['controller']} | {t['avg_pos_err']:.3f} ± {t['avg_pos_err_ci95']:.3f} | "
                     f"{dp[0]:+.3f} ± {dp[1]:.3f} | {t['avg_dist_err']:.3f} | {dd[0]:+.3f} ± {dd[1]:.3f} | "
                     f"{100 * t['success_rate']:.1f} | {v['avg_pos_err']:.3f} |")
    lines += ["", "Per-follower return (triangle, 100 episodes, seed 7):", "",
              "| policy | follower 1 | follower 2 | follower 3 | " + " | ".join(FOLLOWER_REWARD_TERMS) + " |",
              "|---|---|---|---|" + "---|" * len(FOLLOWER_REWARD_TERMS)]
    for name, r in report["returns"].items():
        lines.append(f"| {name} | " + " | ".join(f"{x:.1f}" for x in r["per_follower"]) + " | "
                     + " | ".join(f"{r['terms_per_follower_mean'][k]:.1f}" for k in FOLLOWER_REWARD_TERMS) + " |")
    if report["critics"]:
        lines += ["", "Trained critics on the FF + PD states of those episodes (a* = the damping residual):", "",
                  "| checkpoint | updates | follower | Q(s,a*) − Q(s,0), critics 1/2 | share > 0 | "
                  "std of Q over states | cos(dQ/da at 0, a*) | mean abs(a_π) | cos(a_π, a*) | mean abs(a*) |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for c in report["critics"]:
            for i, f in enumerate(c["followers"]):
                lines.append(f"| {c['checkpoint']} | {c['updates']} | {i + 1} | "
                             f"{f['dq_mean'][0]:+.2f} / {f['dq_mean'][1]:+.2f} | "
                             f"{100 * f['dq_positive_share'][0]:.0f} % / {100 * f['dq_positive_share'][1]:.0f} % | "
                             f"{f['q_std_over_states'][0]:.0f} | {f['cos_grad_astar']:.3f} | {f['abs_a_pi']:.2f} | "
                             f"{f['cos_api_astar']:.3f} | {f['abs_a_star']:.2f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=cli.episodes_type, default=200)
    p.add_argument("--seed", type=cli.seed_type, default=0)
    p.add_argument("--damping", type=cli.float_in(0.0, 1e6), nargs="+", default=[1.0, 0.5], help="c of the damping residual rows")
    p.add_argument("--linear", type=pair_type("K", "C"), nargs="*", default=[(5.0, 1.5)], metavar="K:C",
                   help="rows with the residual a = clip(k e - c e_dot): K_p + k, K_d - c within its authority")
    p.add_argument("--gains", type=pair_type("KP", "KD"), nargs="*",
                   default=[(5.0, 0.5), (7.5, 1.5), (7.5, 0.5), (10.0, 0.0)], metavar="KP:KD")
    p.add_argument("--critic", type=Path, nargs="*", default=[],
                   help="follower run folders (recipes/sac_followers_per.py, triangle) whose checkpointed critics "
                        "to probe")
    p.add_argument("--followers", type=existing_file, default=None,
                   help="a learned residual to test beside the others (default: the shipped one, if any)")
    p.add_argument("--threads", type=cli.threads_type, default=1)
    p.add_argument("--out", type=cli.output_dir, required=True)
    args = p.parse_args(argv)
    if args.followers is None and shipped_followers_path().exists():
        args.followers = shipped_followers_path()
    for path in args.critic:                     # refuse a bad run folder now, not after minutes of evaluation
        check_critic_run(path)
    learned = None if args.followers is None else load_follower_policy(args.followers)
    for formation in ("triangle", "line") if learned is not None else ():
        if why := learned.mismatch(_cfg(formation)):
            raise ConfigError(f"--followers {args.followers}: {why}")
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    leader = load_leader_policy()
    report = {"command": "python recipes/residual_diagnostics.py " + " ".join(sys.argv[1:] if argv is None else argv),
              "episodes": args.episodes, "seed": args.seed, "threads": args.threads,
              "controllers": part1(args, leader, learned)}
    ro0, valid0 = probe_rollout(leader, None)
    ro1, valid1 = probe_rollout(leader, DampingResidual(args.damping[0]))
    report["returns"] = {"FF + PD": returns(ro0, valid0),
                         f"FF + PD + damping residual c = {args.damping[0]:g}": returns(ro1, valid1)}
    report["critics"] = [critic_report(path, ro0, valid0, args.damping[0]) for path in args.critic]
    report["wall_s"] = time.perf_counter() - t0
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "diagnostics.json").write_text(json.dumps(report, indent=2))
    (args.out / "diagnostics.md").write_text(markdown(report))
    print(markdown(report))
    return report


if __name__ == "__main__":
    cli.run(main)
