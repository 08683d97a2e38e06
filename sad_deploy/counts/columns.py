"""Count fields as columns: only the fields that occur, each in the narrowest unsigned type.

A placed official SAD run has ~10^8 (node, core, step) cells, each with a few of the 16
`OpCounts` fields set (a neuron node's cells carry updates, spikes and packets; a synapse
node's only synaptic events). A full int64 row per cell is 128 bytes; a column per occurring
field in uint8..uint32 is a few bytes per field, and an absent field costs nothing.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Final

import numpy as np

from sad_deploy.counts.ops import FIELD_NAMES, OpCounts
from sad_deploy.errors import ExecutionError

FLOAT_EXACT: Final = 2**53
"""Integers below this add exactly in float64."""

INT64_SAFE: Final = 2**62
"""Sums stay exact in int64 below this (tables fall back to Python ints above it)."""

_UNSIGNED: Final = (np.uint8, np.uint16, np.uint32)


def narrow(values: np.ndarray) -> np.ndarray:
    """``values`` (non-negative integers) in the smallest unsigned type that holds them."""
    top = int(values.max(initial=0))
    for dtype in _UNSIGNED:
        if top <= np.iinfo(dtype).max:
            return values.astype(dtype, copy=False)
    return values.astype(np.int64, copy=False)


def trusted(row: Sequence[int]) -> OpCounts:
    """An OpCounts from a row of validated sums (skips the per-field checks)."""
    obj = object.__new__(OpCounts)
    for name, value in zip(FIELD_NAMES, row, strict=True):
        object.__setattr__(obj, name, value)
    return obj


@dataclass(frozen=True, slots=True)
class Columns:
    """``n`` count records as one array per occurring field (absent fields are zero)."""

    n: int
    fields: Mapping[str, np.ndarray]

    @classmethod
    def of(cls, n: int, fields: Mapping[str, np.ndarray]) -> Columns:
        """Columns of the given fields; all-zero ones are dropped, the rest narrowed."""
        kept = {}
        for name in FIELD_NAMES:
            col = fields.get(name)
            if col is not None and len(col) != n:
                raise ExecutionError(f"count column {name} has {len(col)} values, not {n}")
            if col is not None and col.any():
                kept[name] = narrow(col)
        return cls(n, MappingProxyType(kept))

    @classmethod
    def of_rows(cls, rows: np.ndarray) -> Columns:
        """From an (n, len(FIELD_NAMES)) matrix."""
        return cls.of(len(rows), {f: rows[:, i] for i, f in enumerate(FIELD_NAMES)})

    def column(self, name: str) -> np.ndarray:
        """One field over the records (zeros when absent)."""
        col = self.fields.get(name)
        return np.zeros(self.n, dtype=np.uint8) if col is None else col

    def take(self, index: np.ndarray) -> Columns:
        """The records at ``index``."""
        return Columns(len(index), MappingProxyType({f: c[index] for f, c in self.fields.items()}))

    def row(self, i: int) -> OpCounts:
        """Record ``i`` as OpCounts."""
        return trusted([int(self.fields[f][i]) if f in self.fields else 0 for f in FIELD_NAMES])

    def records(self, chunk: int = 65536) -> Iterator[OpCounts]:
        """Every record as OpCounts, in order, built a chunk at a time."""
        for lo in range(0, self.n, chunk):
            hi = min(lo + chunk, self.n)
            cols = [self.fields[f][lo:hi].tolist() if f in self.fields else None
                    for f in FIELD_NAMES]  # fmt: skip
            zeros = [0] * (hi - lo)
            yield from map(trusted, zip(*(zeros if c is None else c for c in cols), strict=True))

    def total(self) -> OpCounts:
        """Field-wise sum (exact Python ints)."""
        return trusted([_exact_sum(self.fields[f]) if f in self.fields else 0 for f in FIELD_NAMES])

    def max_total(self) -> int:
        """The largest field sum (bounds every partial sum)."""
        return max((_exact_sum(c) for c in self.fields.values()), default=0)


def _exact_sum(col: np.ndarray) -> int:
    return int(col.sum(dtype=np.uint64 if col.dtype.kind == "u" else np.int64))


def concat(parts: Sequence[Columns]) -> Columns:
    """Records of ``parts`` one after another."""
    n = sum(p.n for p in parts)
    names = [f for f in FIELD_NAMES if any(f in p.fields for p in parts)]
    fields = {f: np.concatenate([p.column(f) for p in parts]) if parts else np.zeros(0, np.uint8)
              for f in names}  # fmt: skip
    return Columns.of(n, fields)


def group_sums(inverse: np.ndarray, groups: int, cols: Columns) -> Columns:
    """Per-group field sums: record i goes to group ``inverse[i]``."""
    if cols.max_total() < FLOAT_EXACT:  # bincount's float64 sums are then exact
        sums = {f: narrow(np.rint(np.bincount(inverse, weights=c, minlength=groups)))
                for f, c in cols.fields.items()}  # fmt: skip
        return Columns.of(groups, sums)
    present, merged = merge(inverse, cols)  # exact int64 sums; groups with no record stay 0
    full = {}
    for f in merged.fields:
        full[f] = np.zeros(groups, dtype=np.int64)
        full[f][present] = merged.column(f)
    return Columns.of(groups, full)


def merge(codes: np.ndarray, cols: Columns) -> tuple[np.ndarray, Columns]:
    """Sorted unique int64 ``codes`` and the field sums of the records of each.

    One stable sort and int64 ``reduceat`` sums: about 24 bytes per record besides the
    columns (``np.unique`` with an inverse and float64 bincounts would take twice that).
    """
    if not len(codes):
        return codes.astype(np.int64), cols
    order = np.argsort(codes, kind="stable")
    ordered = codes[order]
    starts = np.flatnonzero(np.r_[True, ordered[1:] != ordered[:-1]])
    uniq = ordered[starts]
    del ordered
    sums = {f: narrow(np.add.reduceat(c[order], starts, dtype=np.int64))
            for f, c in cols.fields.items()}  # fmt: skip
    return uniq.astype(np.int64, copy=False), Columns.of(len(uniq), sums)
