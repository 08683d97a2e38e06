"""`CountTable` and `CountAccumulator`: a run's counts by (node, core, step).

Cells are held as int64 key codes and narrow count columns (`counts.coded`), and every view
(cells, by node, core, step and core-step) is a lazy mapping over them: a placed official run
has ~10^8 cells. Sums beyond int64 fall back to exact Python-int dictionaries.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np

from sad_deploy.counts.coded import Block, CodedCells, block_of, by_core, core_key
from sad_deploy.counts.columns import INT64_SAFE, Columns
from sad_deploy.counts.core_steps import CoreSteps
from sad_deploy.counts.ops import FIELD_NAMES, HOST, ZERO, CellKey, CoreId, OpCounts
from sad_deploy.counts.views import CodedView
from sad_deploy.errors import ExecutionError


def _sum_by(cells: Mapping[CellKey, OpCounts], key: Any) -> Mapping[Any, OpCounts]:
    """Sums of `cells` grouped by `key(cell_key)`, as a read-only mapping in sorted-key order."""
    groups: dict[Any, OpCounts] = {}
    for cell, counts in cells.items():
        k = key(cell)
        groups[k] = groups.get(k, ZERO) + counts
    return MappingProxyType(dict(sorted(groups.items(), key=lambda kv: _order(kv[0]))))


def _order(key: object) -> tuple[object, ...]:
    """Sort key that puts the host (None) before numbered cores and orders tuples likewise."""
    parts = key if isinstance(key, tuple) else (key,)
    return tuple((0, "") if p is None else (1, p) for p in parts)


def _check_key(key: CellKey) -> None:
    _, core, step = key
    if type(step) is not int or step < 0 or (core is not None and core < 0):
        raise ExecutionError(
            f"count cell {key!r}: the step must be an int >= 0 and the core an int "
            ">= 0 or HOST (None)"
        )


def _blocks_of(cells: Mapping[CellKey, OpCounts], names: dict[str, int]) -> list[Block] | None:
    """One block per node of individual cells, or None when a value is too large for int64."""
    per: dict[int, tuple[list[int], list[int], list[list[int]]]] = {}
    top = 0
    for (n, c, s), counts in cells.items():
        core, step, rows = per.setdefault(names.setdefault(n, len(names)), ([], [], []))
        core.append(-1 if c is None else c)
        step.append(s)
        row = [getattr(counts, f) for f in FIELD_NAMES]
        top = max(top, *row)
        rows.append(row)
    if top >= INT64_SAFE // max(len(cells), 1):
        return None
    width = len(FIELD_NAMES)
    return [
        block_of(node, core, step, Columns.of_rows(np.array(rows, np.int64).reshape(-1, width)))
        for node, (core, step, rows) in per.items()
    ]


def _table_of(coded: CodedCells) -> CountTable:
    core_step = coded.by_core_step()
    return CountTable(
        cells=coded.cells(),
        by_node=coded.by_node(),
        by_core=by_core(core_step, coded.n_step),
        by_step=coded.by_step(),
        by_core_step=core_step,
        total=coded.cols.total(),
    )


@dataclass(frozen=True, slots=True)
class CountTable:
    """Counts keyed by (node, core, step) with read-only sums by node, core, step and core-step."""

    cells: Mapping[CellKey, OpCounts]
    by_node: Mapping[str, OpCounts]
    by_core: Mapping[CoreId, OpCounts]
    by_step: Mapping[int, OpCounts]
    by_core_step: Mapping[tuple[CoreId, int], OpCounts]
    total: OpCounts

    @classmethod
    def from_cells(cls, cells: Iterable[tuple[CellKey, OpCounts]]) -> CountTable:
        """Build a table from (key, counts) pairs; repeated keys are summed, zero cells kept."""
        merged: dict[CellKey, OpCounts] = {}
        for key, counts in cells:
            _check_key(key)
            merged[key] = merged.get(key, ZERO) + counts
        return cls._of(merged)

    @classmethod
    def _of(cls, merged: Mapping[CellKey, OpCounts]) -> CountTable:
        names: dict[str, int] = {}
        blocks = _blocks_of(merged, names)
        if blocks is not None:
            return _table_of(CodedCells.of_blocks(list(names), blocks))
        frozen = MappingProxyType(dict(merged))  # beyond int64: exact Python-int sums
        return cls(
            cells=frozen,
            by_node=_sum_by(frozen, lambda k: k[0]),
            by_core=_sum_by(frozen, lambda k: k[1]),
            by_step=_sum_by(frozen, lambda k: k[2]),
            by_core_step=_sum_by(frozen, lambda k: (k[1], k[2])),
            total=sum(frozen.values(), ZERO),
        )

    def __add__(self, other: CountTable) -> CountTable:
        """Cell-wise sum of two tables."""
        if not isinstance(other, CountTable):
            return NotImplemented
        return CountTable.from_cells([*self.cells.items(), *other.cells.items()])

    @property
    def n_steps(self) -> int:
        """Number of global time steps covered: the largest step index + 1 (0 when empty)."""
        return max(self.by_step, default=-1) + 1

    @property
    def host(self) -> OpCounts:
        """Counts of work on the host (core id `HOST`)."""
        return self.by_core.get(HOST, ZERO)

    def core_steps(self, n_steps: int | None = None) -> CoreSteps:
        """The cells of `per_core_steps` that hold counts, as arrays (latency's fast input)."""
        steps = self._steps_at_least(n_steps)
        cells = self.by_core_step
        if isinstance(cells, CodedView):
            view_steps = max(self.n_steps, 1)
            on_core = np.flatnonzero(cells.codes >= view_steps)  # code < S: the host
            core = cells.codes[on_core] // view_steps - 1
            step = cells.codes[on_core] % view_steps
            cols = cells.columns.take(on_core)
        else:
            keys = [k for k in cells if k[0] is not None]
            core = np.asarray([k[0] for k in keys], dtype=np.int64)
            step = np.asarray([k[1] for k in keys], dtype=np.int64)
            rows = [[getattr(cells[k], f) for f in FIELD_NAMES] for k in keys]
            cols = Columns.of_rows(np.asarray(rows, dtype=np.int64).reshape(-1, len(FIELD_NAMES)))
        cores, index = np.unique(core, return_inverse=True)
        return CoreSteps(cores, index.reshape(-1), step, cols, steps)

    def core_fields(self, cores: np.ndarray, names: Sequence[str]) -> dict[str, np.ndarray]:
        """Per-core totals of fields ``names`` for each of ``cores`` (0 where a core has none)."""
        cores = np.asarray(cores, dtype=np.int64)
        view = self.by_core
        if not isinstance(view, CodedView):
            rows = [view.get(int(c), ZERO) for c in cores.tolist()]
            return {f: np.asarray([getattr(r, f) for r in rows], dtype=np.int64) for f in names}
        if not len(view.codes):
            return {f: np.zeros(len(cores), dtype=np.int64) for f in names}
        codes = cores + 1  # by_core's code of core c is c + 1 (0: the host)
        at = np.minimum(np.searchsorted(view.codes, codes), len(view.codes) - 1)
        hit = view.codes[at] == codes
        cols = view.columns
        return {f: np.where(hit, cols.column(f)[at], 0).astype(np.int64) for f in names}

    def _steps_at_least(self, n_steps: int | None) -> int:
        steps = self.n_steps if n_steps is None else n_steps
        if steps < self.n_steps:
            raise ExecutionError(f"n_steps={steps} is less than the table's {self.n_steps} steps")
        return steps

    def per_core_steps(self, n_steps: int | None = None) -> Mapping[int, tuple[OpCounts, ...]]:
        """Core id -> counts of each global step 0..n_steps-1 (zeros where idle); no host.

        This is the input of `latency.estimate`.
        """
        steps = self._steps_at_least(n_steps)
        rows: defaultdict[int, list[OpCounts]] = defaultdict(lambda: [ZERO] * steps)
        for (core, step), counts in self.by_core_step.items():
            if core is not None:
                rows[core][step] = counts
        return MappingProxyType({c: tuple(rows[c]) for c in sorted(rows)})


class CountAccumulator:
    """Mutable builder for a `CountTable`, for the executor's inner loop.

    Single cells (`add`) and whole blocks of (core, step) cells of one node as arrays
    (`add_block`, what vectorised counting produces) are merged when frozen. Blocks keep only
    the fields given, in narrow types; freezing merges them node by node into the table's
    columns, which then stand in for them (a later freeze starts from those).
    """

    __slots__ = ("_blocks", "_cells", "_frozen", "_names")

    def __init__(self) -> None:
        self._cells: dict[CellKey, OpCounts] = {}
        self._names: dict[str, int] = {}
        self._blocks: list[Block] = []
        self._frozen: CodedCells | None = None

    def add(self, node: str, core: CoreId, step: int, counts: OpCounts) -> None:
        """Add `counts` to the cell (node, core, step)."""
        key = (node, core, step)
        self._cells[key] = self._cells.get(key, ZERO) + counts

    def add_block(
        self, node: str, cores: np.ndarray, steps: np.ndarray, **values: np.ndarray
    ) -> None:
        """Add one cell per (cores[i], steps[i]) of ``node`` (core -1 = host), fields by name.

        Values are integer arrays aligned with ``cores``; absent fields are 0.
        """
        unknown = sorted(set(values) - set(FIELD_NAMES))
        if unknown:
            raise ExecutionError(f"{node}: unknown count field(s) {unknown}")
        negative = any(len(v) and int(v.min()) < 0 for v in values.values())
        effective, dense = values.get("mac_effective"), values.get("mac_dense", 0)
        if negative or (effective is not None and bool((effective > dense).any())):
            raise ExecutionError(f"{node}: a count block has negative or inconsistent counts")
        index = self._names.setdefault(node, len(self._names))
        self._blocks.append(block_of(index, cores, steps, Columns.of(len(cores), values)))

    def freeze(self) -> CountTable:
        """The table of everything added so far."""
        names = dict(self._names)
        single = _blocks_of(self._cells, names) if self._cells else []
        if single is None:  # beyond int64: the exact Python-int path
            cells = [*self._cells.items(), *_block_cells(self._all_blocks(), list(names))]
            return CountTable.from_cells(cells)
        blocks = [*self._all_blocks(), *single]
        self._blocks, self._cells = [], {}
        self._names = names
        self._frozen = CodedCells.of_blocks(list(names), blocks)
        return _table_of(self._frozen)

    def _all_blocks(self) -> list[Block]:
        done = [] if self._frozen is None else self._frozen.blocks()
        return [*done, *self._blocks]


def _block_cells(blocks: list[Block], names: list[str]) -> Iterator[tuple[CellKey, OpCounts]]:
    for node, core, step, cols in blocks:
        for c, s, r in zip(core.tolist(), step.tolist(), cols.records(), strict=True):
            yield (names[node], core_key(c), s), r
