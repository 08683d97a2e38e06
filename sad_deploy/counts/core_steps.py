"""`CoreSteps`: per-(core, step) counts as arrays, for the latency model's vectorised pass.

A placed SAD run has tens of thousands of cores and ~84 global steps; one `OpCounts` object per
(core, step) made latency a pure-Python loop over millions of records. Here only the cells that
hold counts are kept, as parallel int64 arrays; an absent cell is an idle core (all zeros).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from sad_deploy.counts.columns import Columns
from sad_deploy.counts.ops import FIELD_NAMES, OpCounts


@dataclass(frozen=True, slots=True)
class CoreSteps:
    """Counts of the (core, step) cells that have any, host excluded.

    ``cores`` lists every core id of the run in ascending order (also cores whose cells are
    all zeros); ``core_index[i]`` indexes it for cell i.
    """

    cores: np.ndarray
    core_index: np.ndarray
    step: np.ndarray
    cols: Columns
    n_steps: int

    @classmethod
    def of_cells(cls, cells: Iterable[tuple[int, int, Sequence[int]]], n_steps: int) -> CoreSteps:
        """From (core, step, field row) triples."""
        items = list(cells)
        core = np.asarray([c for c, _, _ in items], dtype=np.int64)
        step = np.asarray([s for _, s, _ in items], dtype=np.int64)
        rows = np.asarray([r for _, _, r in items], dtype=np.int64).reshape(-1, len(FIELD_NAMES))
        cores, index = np.unique(core, return_inverse=True)
        return cls(cores, index.reshape(-1), step, Columns.of_rows(rows), n_steps)

    @classmethod
    def of_rows(cls, per_core_steps: Mapping[int, Sequence[OpCounts]]) -> CoreSteps:
        """From core id -> one OpCounts per global step (the public latency input)."""
        n_steps = max((len(r) for r in per_core_steps.values()), default=0)
        cells = [
            (core, s, [getattr(c, f) for f in FIELD_NAMES])
            for core, row in per_core_steps.items()
            for s, c in enumerate(row)
        ]
        steps = cls.of_cells(cells, n_steps)
        # Keep cores whose row is empty (no steps) so that they are still "used".
        missing = sorted(set(per_core_steps) - set(steps.cores.tolist()))
        if not missing:
            return steps
        cores = np.asarray(sorted([*steps.cores.tolist(), *missing]), dtype=np.int64)
        index = np.searchsorted(cores, steps.cores[steps.core_index])
        return cls(cores, index, steps.step, steps.cols, n_steps)

    def column(self, name: str) -> np.ndarray:
        """One field over the cells (int64)."""
        return self.cols.column(name).astype(np.int64)

    def total(self) -> OpCounts:
        """Field-wise sum over every cell (exact Python ints)."""
        return self.cols.total()


__all__ = ["CoreSteps"]
