"""Torch threads for the suite: 1 by default; ``HHYPIDRL_TEST_THREADS=2`` reruns it on two (``.ci/run`` does both),
so no test depends on the thread count (reductions split differently across threads)."""
import os

import pytest
import torch

torch.set_num_threads(int(os.environ.get("HHYPIDRL_TEST_THREADS", "1")))


@pytest.fixture(scope="module")
def small_line_table(tmp_path_factory):
    """A min-time table of the line at ``a_f = 2`` solved in seconds (``_recipes.SMALL_TABLE``), saved to a file."""
    from _recipes import SMALL_TABLE, load_recipe
    path = tmp_path_factory.mktemp("table") / "line.pt"
    load_recipe("min_time_leader").main(SMALL_TABLE + ["--table", str(path)])
    return path
