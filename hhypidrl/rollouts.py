"""Deterministic evaluation rollouts that stop once every world has finished its first episode."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp
from tqdm.auto import tqdm

#: evaluations of more episodes than this show a progress bar (stderr)
LONG_EVAL = 1000


@torch.no_grad()
def rollout_first_episodes(env, policy, max_steps: int, *, chunk: int = 50,
                           tensordict: TensorDictBase | None = None, progress: bool = False) -> TensorDictBase:
    """Roll ``env`` (batch ``[B]``) without auto-reset, ``chunk`` steps at a time, until every world
    has been done once or ``max_steps`` steps have passed: a ``[B, T]`` rollout with ``T <= max_steps``.

    Steps after a world's first done are still taken (and must be masked by the caller); stopping
    early saves most of the cost when episodes are much shorter than the horizon. ``progress``: a bar of the steps
    and of the worlds still running (stderr).
    """
    td = env.reset() if tensordict is None else tensordict
    parts, steps = [], 0
    ever_done = None
    bar = tqdm(total=max_steps, unit="step", desc="rollout", leave=False) if progress else None
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        while steps < max_steps:
            n = min(chunk, max_steps - steps)
            part = env.rollout(n, policy, tensordict=td, auto_reset=False, break_when_any_done=False)
            parts.append(part)
            steps += n
            done = part.get(("next", "done")).any(-2).view(-1)
            ever_done = done if ever_done is None else ever_done | done
            if bar is not None:
                bar.update(n)
                bar.set_postfix(running=int((~ever_done).sum()))
            if bool(ever_done.all()):
                break
            td = step_mdp(part[..., -1], exclude_action=False)
    if bar is not None:
        bar.close()
    return torch.cat(parts, dim=-1) if len(parts) > 1 else parts[0]
