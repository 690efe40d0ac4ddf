"""How far ahead must the predictive escape look? The steps at which a leader leaves the world.

    python benchmarks/leader_exit_steps.py --follower-accel 3 --episodes 1000 --seed 12345 \
        --json docs/results/accel/predict_escape/exit_steps.json

Runs the leader shipped for each ``--formations`` entry and ``--follower-accel`` (deterministic, the limit's axis
fallback on, as under the escape) on ``--episodes`` starts from ``--seed`` (validation starts by default: the
horizon must not be read off the test episodes), uniform and edge-facing (``--edge-starts``), and lists for each the
episodes that leave the world, the step at which they do and whether their start is in the escape's gate (slower
than ``EdgeEscapeConfig.max_speed``, target behind). ``EdgeEscapeConfig.horizon`` must cover these steps
(docs/acceleration.md).
"""
from __future__ import annotations

import argparse
import time

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from hhypidrl import cli
from hhypidrl.agents.escape import escape_gate
from hhypidrl.agents.leader import formation_aware_leader_path, load_leader_env_config, load_leader_policy
from hhypidrl.config import EdgeEscapeConfig
from hhypidrl.envs.factory import make_leader_env
from hhypidrl.runs import write_json


def exit_steps(policy, config, episodes: int, seed: int, device=None) -> dict:
    """The episodes of ``config``'s env from ``seed`` that ``policy`` (deterministic) drives out of the world: the
    step each leaves at, whether its start is in the escape's gate, and how many neither reach nor leave (time
    out)."""
    env = make_leader_env(config, num_envs=episodes, device=device, seed=seed)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.reset()
        gate = escape_gate(td["observation"], config.world, config.robot, EdgeEscapeConfig())
        step = torch.zeros(episodes, dtype=torch.long, device=td.device)
        out = torch.zeros(episodes, dtype=torch.bool, device=td.device)
        reached = torch.zeros(episodes, dtype=torch.bool, device=td.device)
        done = torch.zeros(episodes, dtype=torch.bool, device=td.device)
        for k in range(config.world.max_steps):
            td = env.step(policy(td))
            nxt = td["next"]
            end = nxt["done"][:, 0] & ~done
            step[end] = k + 1
            out |= end & nxt["terminated"][:, 0] & ~nxt["reached"][:, 0]
            reached |= end & nxt["reached"][:, 0]
            done |= end
            if bool(done.all()):
                break
            td = env.step_mdp(td)
    rows = out.nonzero().view(-1)
    return {"episodes": episodes, "exits": int(rows.numel()), "exit_steps": step[rows].tolist(),
            "exit_episodes": rows.tolist(), "gated": gate[rows].tolist(), "timeouts": int((~(out | reached)).sum())}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--formations", nargs="+", default=["triangle", "line"])
    p.add_argument("--follower-accel", type=cli.follower_accel_type, default=3.0, metavar="A_F")
    p.add_argument("--edge-starts", type=cli.float_in(0.0, 1.0), nargs="+", default=[0.0, 1.0], metavar="SHARE")
    p.add_argument("--episodes", type=cli.episodes_type, default=1000)
    p.add_argument("--seed", type=cli.seed_type, default=12345)
    p.add_argument("--threads", type=cli.threads_type, default=1)
    p.add_argument("--json", type=cli.json_file, default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    t0, result = time.perf_counter(), {}
    for formation in args.formations:
        path = formation_aware_leader_path(formation, args.follower_accel)
        policy, trained = load_leader_policy(path), load_leader_env_config(path)
        for share in args.edge_starts:
            config = trained.replace(robot=trained.robot.replace(edge_start_share=share),
                                     feasibility=trained.feasibility.replace(accel_axis_fallback=True))
            row = exit_steps(policy, config, args.episodes, args.seed)
            result[f"{formation}_edge{share:g}"] = row
            span = (f"steps {min(row['exit_steps'])}-{max(row['exit_steps'])}, {sum(row['gated'])} gated"
                    if row["exits"] else "none")
            print(f"{formation}, edge-facing share {share:g}: {row['exits']} of {args.episodes} leave the world "
                  f"({span}); {row['timeouts']} time out", flush=True)
    result.update(seed=args.seed, follower_accel=args.follower_accel, wall_s=time.perf_counter() - t0)
    if args.json is not None:
        write_json(result, args.json)
    return result


if __name__ == "__main__":
    main()
