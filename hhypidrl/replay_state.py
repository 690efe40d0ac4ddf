"""Save and restore the filled part of a TorchRL replay buffer (uniform or prioritised).

TorchRL's ``ReplayBuffer.dumps`` writes the whole storage, filled or not (an 800 k-slot buffer is
~460 MB and 2 s for a few thousand transitions) and its priorities through a Python loop over every
slot. Here only the ``len(rb)`` stored rows are kept, with the writer's cursor and, for prioritised
buffers, the segment-tree values, the running maximum priority and the sampler's generator, so sampling after a restore
is the same as before the save. The trainer writes :func:`buffer_state`'s output with
``hhypidrl.checkpoints.save_checkpoint(..., "buffer")``: the rows (a TensorDict) become plain tensors there, so the
file loads with ``weights_only=True`` and nothing in it is unpickled as code.
"""
from __future__ import annotations

import torch
from torchrl.data import TensorDictPrioritizedReplayBuffer, TensorDictReplayBuffer


def buffer_state(rb: TensorDictReplayBuffer) -> dict:
    """What :func:`restore_buffer` needs: the stored rows (CPU), writer cursor, priorities (if any)."""
    n = len(rb)
    state = {"len": n, "capacity": rb.storage.max_size, "writer": dict(rb._writer.state_dict())}
    if n:
        state["data"] = rb.storage[:n].exclude("index").cpu()
    if isinstance(rb, TensorDictPrioritizedReplayBuffer):
        s, idx = rb.sampler, torch.arange(n)
        state["priority"] = {"sum": torch.as_tensor(s._sum_tree[idx]).clone() if n else torch.zeros(0),
                             "min": torch.as_tensor(s._min_tree[idx]).clone() if n else torch.zeros(0),
                             "max": s._max_priority, "beta": s.beta,
                             "rng": s._rng.get_state() if s._rng is not None else None}
    return state


def restore_buffer(rb: TensorDictReplayBuffer, state: dict) -> None:
    """Fill an empty buffer of the same capacity from :func:`buffer_state`'s output."""
    if len(rb):
        raise ValueError("restore_buffer needs an empty buffer")
    if state["capacity"] != rb.storage.max_size:
        raise ValueError(f"saved buffer capacity {state['capacity']} differs from this buffer's {rb.storage.max_size} "
                         "(buffer_size must not change on resume)")
    n = state["len"]
    if n:
        rb.extend(state["data"].to(rb.storage.device))
    rb._writer.load_state_dict(state["writer"])
    if "priority" in state and n:
        p, s, idx = state["priority"], rb.sampler, torch.arange(n)
        s._sum_tree[idx] = p["sum"].to(torch.float32)
        s._min_tree[idx] = p["min"].to(torch.float32)
        s._max_priority = p["max"]
        s.beta = p["beta"]
        if p.get("rng") is not None:
            if s._rng is None:
                s._rng = torch.Generator()
            s._rng.set_state(p["rng"])
