"""`CountTable` and `CountAccumulator`: a run's counts by (node, core, step), as int64 rows."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import ItemsView, Iterable, Iterator, Mapping, ValuesView
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Final

import numpy as np

from sad_deploy.counts.core_steps import CoreSteps
from sad_deploy.counts.ops import (
    _FIELD_INDEX,
    FIELD_NAMES,
    HOST,
    ZERO,
    CellKey,
    CoreId,
    OpCounts,
)
from sad_deploy.errors import ExecutionError

_FLOAT_EXACT: Final = 2**53
"""Integers below this add exactly in float64."""

_INT64_SAFE: Final = 2**62
"""Sums stay exact in int64 below this (the table falls back to Python ints above it)."""


def _trusted(row: list[int]) -> OpCounts:
    """An OpCounts from a row of validated sums (skips the per-field checks)."""
    obj = object.__new__(OpCounts)
    for name, value in zip(FIELD_NAMES, row, strict=True):
        object.__setattr__(obj, name, value)
    return obj


class _Rows(Mapping[Any, OpCounts]):
    """Read-only mapping key -> counts held as int64 rows; OpCounts are built when read.

    A placed run has hundreds of thousands of cells; building them lazily keeps freezing a
    table a few numpy reductions.
    """

    __slots__ = ("_index", "_keys", "_made", "_rows")

    def __init__(self, keys: list[Any], rows: np.ndarray) -> None:
        self._keys, self._rows = keys, rows
        self._index: dict[Any, int] | None = None
        self._made: list[OpCounts] | None = None

    def _all(self) -> list[OpCounts]:
        if self._made is None:
            self._made = [_trusted(r) for r in self._rows.tolist()]
        return self._made

    def __getitem__(self, key: Any) -> OpCounts:
        if self._index is None:
            self._index = {k: i for i, k in enumerate(self._keys)}
        i = self._index[key]
        return self._all()[i] if self._made is not None else _trusted(self._rows[i].tolist())

    def __iter__(self) -> Iterator[Any]:
        return iter(self._keys)

    @property
    def rows(self) -> np.ndarray:
        """The int64 field rows, in key order."""
        return self._rows

    def __len__(self) -> int:
        return len(self._keys)

    def values(self) -> ValuesView[OpCounts]:
        return dict(zip(self._keys, self._all(), strict=True)).values()

    def items(self) -> ItemsView[Any, OpCounts]:
        return dict(zip(self._keys, self._all(), strict=True)).items()

    def __repr__(self) -> str:
        return f"{{{', '.join(f'{k!r}: {v!r}' for k, v in self.items())}}}"


def _group(keys: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sorted unique int64 ``keys`` and the row sums of each."""
    if not len(keys):
        return keys, rows
    uniq, inverse = np.unique(keys, return_inverse=True)
    inverse = inverse.reshape(-1)
    if int(rows.sum(axis=0).max(initial=0)) < _FLOAT_EXACT:  # bincount sums are exact
        sums = [np.bincount(inverse, weights=col, minlength=len(uniq)) for col in rows.T]
        return uniq, np.rint(np.stack(sums, axis=1)).astype(np.int64)
    order = np.argsort(inverse, kind="stable")
    starts = np.flatnonzero(np.r_[True, np.diff(inverse[order]) != 0])
    return uniq, np.add.reduceat(rows[order], starts, axis=0)


def _core_key(core: int) -> CoreId:
    return None if core < 0 else core


@dataclass(frozen=True, slots=True)
class _Columns:
    """Cells as columns: node index (into ``names``), core (-1 = host), step, field rows."""

    names: list[str]
    node: np.ndarray
    core: np.ndarray
    step: np.ndarray
    rows: np.ndarray

    @classmethod
    def of(cls, names: list[str], parts: list[tuple[np.ndarray, ...]]) -> _Columns:
        if not parts:
            empty = np.zeros(0, dtype=np.int64)
            return cls(names, empty, empty, empty, np.zeros((0, len(FIELD_NAMES)), np.int64))
        node, core, step, rows = (np.concatenate(c) for c in zip(*parts, strict=True))
        return cls(names, node, core, step, rows)

    def merged(self) -> _Columns:
        """Repeated (node, core, step) keys summed."""
        n_core = int(self.core.max(initial=-1)) + 2
        n_step = int(self.step.max(initial=0)) + 1
        key = (self.node * n_core + self.core + 1) * n_step + self.step
        k, rows = _group(key, self.rows)
        return _Columns(self.names, k // (n_core * n_step), (k // n_step) % n_core - 1,
                        k % n_step, rows)  # fmt: skip

    def table(self) -> CountTable:
        """The CountTable of already merged columns."""
        cores = [_core_key(c) for c in self.core.tolist()]
        names = self.names
        steps = self.step.tolist()
        cells = [(names[n], c, s) for n, c, s in zip(self.node.tolist(), cores, steps, strict=True)]
        order = sorted(range(len(names)), key=names.__getitem__)
        rank = np.zeros(len(names), dtype=np.int64)
        rank[order] = np.arange(len(names))
        k_node, by_node = _group(rank[self.node], self.rows)
        k_core, by_core = _group(self.core, self.rows)
        k_step, by_step = _group(self.step, self.rows)
        n_step = int(self.step.max(initial=0)) + 1
        k_cs, by_cs = _group((self.core + 1) * n_step + self.step, self.rows)
        core_steps = [(_core_key(k // n_step - 1), k % n_step) for k in k_cs.tolist()]
        return CountTable(
            cells=_Rows(cells, self.rows),
            by_node=_Rows([names[order[i]] for i in k_node.tolist()], by_node),
            by_core=_Rows([_core_key(c) for c in k_core.tolist()], by_core),
            by_step=_Rows(k_step.tolist(), by_step),
            by_core_step=_Rows(core_steps, by_cs),
            total=_trusted(self.rows.sum(axis=0).tolist()),
        )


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


def _columns_of(cells: Mapping[CellKey, OpCounts]) -> _Columns | None:
    """Columns of individual cells, or None when a value is too large for int64 sums."""
    names: dict[str, int] = {}
    node, core, step, rows = [], [], [], []
    for (n, c, s), counts in cells.items():
        node.append(names.setdefault(n, len(names)))
        core.append(-1 if c is None else c)
        step.append(s)
        rows.append([getattr(counts, f) for f in FIELD_NAMES])
    if rows and max(max(r) for r in rows) >= _INT64_SAFE // max(len(rows), 1):
        return None
    node_a, core_a, step_a = (np.array(x, dtype=np.int64) for x in (node, core, step))
    matrix = np.array(rows, dtype=np.int64).reshape(-1, len(FIELD_NAMES))
    return _Columns(list(names), node_a, core_a, step_a, matrix)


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
        columns = _columns_of(merged)
        if columns is not None:
            return columns.table()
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
        keys = [(k, i) for i, k in enumerate(cells) if k[0] is not None]
        if isinstance(cells, _Rows):
            rows = cells.rows[[i for _, i in keys]] if keys else np.zeros((0, len(FIELD_NAMES)))
        else:
            rows = np.asarray([[getattr(cells[k], f) for f in FIELD_NAMES] for k, _ in keys])
        core = np.asarray([k[0] for k, _ in keys], dtype=np.int64)
        cores, index = np.unique(core, return_inverse=True)
        step = np.asarray([k[1] for k, _ in keys], dtype=np.int64)
        return CoreSteps(cores, index.reshape(-1), step, rows.astype(np.int64), steps)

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
    (`add_block`, what vectorised counting produces) are merged when frozen.
    """

    __slots__ = ("_blocks", "_cells", "_names")

    def __init__(self) -> None:
        self._cells: dict[CellKey, OpCounts] = {}
        self._names: dict[str, int] = {}
        self._blocks: list[tuple[np.ndarray, ...]] = []

    def add(self, node: str, core: CoreId, step: int, counts: OpCounts) -> None:
        """Add `counts` to the cell (node, core, step)."""
        key = (node, core, step)
        self._cells[key] = self._cells.get(key, ZERO) + counts

    def add_block(
        self, node: str, cores: np.ndarray, steps: np.ndarray, **values: np.ndarray
    ) -> None:
        """Add one cell per (cores[i], steps[i]) of ``node`` (core -1 = host), fields by name.

        Values are int64 arrays aligned with ``cores``; absent fields are 0.
        """
        rows = np.zeros((len(cores), len(FIELD_NAMES)), dtype=np.int64)
        for name, v in values.items():
            rows[:, _FIELD_INDEX[name]] = v
        if len(rows) and (rows.min() < 0 or bool((rows[:, 2] > rows[:, 1]).any())):
            raise ExecutionError(f"{node}: a count block has negative or inconsistent counts")
        index = self._names.setdefault(node, len(self._names))
        node_col = np.full(len(cores), index, dtype=np.int64)
        self._blocks.append((node_col, cores.astype(np.int64), steps.astype(np.int64), rows))

    def freeze(self) -> CountTable:
        """The table of everything added so far."""
        single = _columns_of(self._cells) if self._cells else None
        if self._cells and single is None:  # beyond int64: the exact Python-int path
            cells = [*self._cells.items(), *_block_cells(self._names, self._blocks)]
            return CountTable.from_cells(cells)
        names = dict(self._names)
        parts = list(self._blocks)
        if single is not None:
            remap = np.array([names.setdefault(n, len(names)) for n in single.names], np.int64)
            parts.append((remap[single.node], single.core, single.step, single.rows))
        return _Columns.of(list(names), parts).merged().table()


def _block_cells(
    names: Mapping[str, int], blocks: list[tuple[np.ndarray, ...]]
) -> Iterator[tuple[CellKey, OpCounts]]:
    by_index = {i: n for n, i in names.items()}
    for node, core, step, rows in blocks:
        for n, c, s, r in zip(node.tolist(), core.tolist(), step.tolist(), rows.tolist(),
                              strict=True):  # fmt: skip
            yield (by_index[n], _core_key(c), s), OpCounts(*r)
