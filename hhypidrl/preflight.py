"""Memory pre-flight: what a run or an evaluation will allocate, checked against the machine before any work (issue
22). Values inside every field's range can still ask for more than the machine has (``hidden=65536`` is 17 GB per
layer, ``world.max_steps=1e9`` a rollout without end): this refuses them in one line that names the fields, instead
of the kernel killing the process minutes later.

The estimates are upper bounds within a small factor of what is measured (rollout bytes per world-step measured on
the formation env with every disturbance and link option on, and on the leader env), not exact accounting.
"""
from __future__ import annotations

import torch

from .config import ConfigError

FLOAT = 4
#: bytes of one world-step of a rollout (the step and its ``next``): measured 212 (leader), 1 568 (3 followers,
#: nominal) and 2 272 (3 followers, `disturbed` with the link stack); rounded up
LEADER_STEP_BYTES = 400
FORMATION_STEP_BYTES = (800, 600)          # + per follower
#: the share of the available memory a run may plan to use (the rest: torch, Python, the page cache)
SHARE = 0.8


def mlp_floats(n_in: int, hidden: int, n_out: int) -> int:
    """Parameters of the two-hidden-layer MLPs of the actors and critics."""
    return n_in * hidden + hidden + hidden * hidden + hidden + hidden * n_out + n_out


def sac_floats(obs_dim: int, act_dim: int, hidden: int) -> int:
    """One SAC agent: actor (+ Adam's two moments), twin critics (+ Adam) and their targets."""
    actor = mlp_floats(obs_dim, hidden, 2 * act_dim)
    critic = mlp_floats(obs_dim + act_dim, hidden, 1)
    return 3 * actor + 2 * critic * 3 + 2 * critic


def transition_bytes(obs_dim: int, act_dim: int) -> int:
    """One stored transition: observation, next observation, action, reward and flags, priority."""
    return (2 * obs_dim + act_dim + 8) * FLOAT + 16


#: copies a rollout or a collector batch lives in at its peak (the chunks and their concatenation; the batch, its
#: reshaped view written into the buffer, and the collector's next one)
COPIES = 3


def rollout_bytes(worlds: int, steps: int, step_bytes: int) -> int:
    """A ``worlds x steps`` rollout at its peak (:data:`COPIES`)."""
    return COPIES * worlds * steps * step_bytes


def formation_step_bytes(n_followers: int) -> int:
    base, per = FORMATION_STEP_BYTES
    return base + per * n_followers


def available_bytes(device) -> int | None:
    """Memory a run on ``device`` may use: free GPU memory for CUDA, ``MemAvailable`` of ``/proc/meminfo`` on the
    CPU; ``None`` where it cannot be read (the check is then skipped)."""
    device = torch.device(device)
    if device.type == "cuda":
        try:
            return int(torch.cuda.mem_get_info(device)[0])
        except (RuntimeError, AssertionError):
            return None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def _gib(n: float) -> str:
    return f"{n / 2 ** 30:.1f} GiB"


def check_memory(needs: dict[str, int], device, what: str = "this run") -> None:
    """Raise one ``ConfigError`` line if the parts of ``needs`` (``{"what, with which fields": bytes}``) add up to
    more than :data:`SHARE` of :func:`available_bytes`, naming the largest parts."""
    total = sum(needs.values())
    free = available_bytes(device)
    if free is None or total <= SHARE * free:
        return
    parts = sorted(needs.items(), key=lambda kv: -kv[1])
    shown = "; ".join(f"{name}: {_gib(b)}" for name, b in parts if b >= 0.05 * total)
    raise ConfigError(f"{what} needs about {_gib(total)} ({shown}) but {torch.device(device).type} has "
                      f"{_gib(free)} available; make those fields smaller")
