"""Where a function waits for the GPU: every synchronising CUDA operation torch reports while it runs (the sync test
of a training step and ``benchmarks/train_step.py``)."""

from __future__ import annotations

import warnings
from typing import Callable, List, Tuple

import torch


def cuda_syncs(fn: Callable[[], object]) -> List[Tuple[str, int]]:
    """(file, line) of every host sync torch's sync debug mode reports while ``fn()`` runs (CUDA only)."""
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("warn")
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            fn()
    finally:
        torch.cuda.set_sync_debug_mode("default")
    return [(w.filename, w.lineno) for w in caught if "synchroniz" in str(w.message)]
