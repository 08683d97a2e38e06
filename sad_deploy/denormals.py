"""Denormal floats flushed to zero for the duration of a run, then the caller's setting back.

Decaying membranes reach denormal floats, which are ~100x slower on CPU, and flushing them
changes no spike. The flag is process-wide CPU state (FTZ/DAZ), so the library scopes it
instead of leaving it set: other code relies on IEEE subnormals (hypothesis refuses to draw
floats while they are flushed).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch


def denormals_are_flushed() -> bool:
    """Whether float32 arithmetic flushes subnormal results to zero right now."""
    product = torch.tensor([1e-38], dtype=torch.float32) * 1e-3  # 1e-41 is subnormal
    return bool(product.item() == 0.0)


@contextmanager
def flushed_denormals() -> Iterator[None]:
    """Flush denormals inside the block (or decorated function); restore the old state after."""
    before = denormals_are_flushed()
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(before)
