"""Torch threads for the suite: 1 by default; ``HHYPIDRL_TEST_THREADS=2`` reruns it on two (``.ci/run`` does both),
so no test depends on the thread count (reductions split differently across threads)."""
import os

import torch

torch.set_num_threads(int(os.environ.get("HHYPIDRL_TEST_THREADS", "1")))
