"""`CodedCells`: merged (node, core, step) cells as int64 codes and count columns.

code = (node * C1 + core + 1) * S + step, with C1 = the largest core + 2 (core -1 is the host)
and S = the largest step + 1. Codes of one node are contiguous, so a table is built node by
node (`of_blocks`) and its marginals are bincounts or one sort of the codes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sad_deploy.counts.columns import Columns, concat, group_sums, merge
from sad_deploy.counts.ops import CoreId
from sad_deploy.counts.views import CodedView

Block = tuple[int, np.ndarray, np.ndarray, Columns]
"""(node index, cores (-1 = host), steps, counts) of some cells of one node."""


def core_key(core: int) -> CoreId:
    """Core id of a stored core number (-1 = host)."""
    return None if core < 0 else core


def _index(value: Any) -> int | None:
    """``value`` as a non-negative int (numpy integers too, as dict keys allowed), else None."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        return None
    return int(value)


def _core_code(core: Any) -> int | None:
    if core is None:
        return 0
    c = _index(core)
    return None if c is None else c + 1


@dataclass(frozen=True, slots=True)
class CodedCells:
    """Merged cells: ``codes`` ascend; ``names`` are the node names by index."""

    names: list[str]
    n_core1: int
    n_step: int
    codes: np.ndarray
    cols: Columns

    @classmethod
    def of_blocks(cls, names: list[str], blocks: list[Block]) -> CodedCells:
        """Merge blocks (repeated keys summed), node by node; ``blocks`` is emptied."""
        n_core1 = max((int(b[1].max(initial=-1)) for b in blocks), default=-1) + 2
        n_step = max((int(b[2].max(initial=0)) for b in blocks), default=0) + 1
        by_node: dict[int, list[Block]] = {}
        for block in blocks:
            by_node.setdefault(block[0], []).append(block)
        blocks.clear()  # each node's blocks are freed once merged
        codes, parts = [], []
        span = n_core1 * n_step
        for node in sorted(by_node):
            mine = by_node.pop(node)
            local = np.concatenate([(b[1].astype(np.int64) + 1) * n_step + b[2] for b in mine])
            uniq, cols = merge(local, concat([b[3] for b in mine]))
            codes.append(uniq + node * span)
            parts.append(cols)
        all_codes = np.concatenate(codes) if codes else np.zeros(0, np.int64)
        return cls(names, n_core1, n_step, all_codes, concat(parts))

    def blocks(self) -> list[Block]:
        """The cells as one block per node (to merge with more)."""
        node = self.codes // self.span
        bounds = np.searchsorted(node, np.arange(len(self.names) + 1))
        out = []
        for i in range(len(self.names)):
            at = np.arange(bounds[i], bounds[i + 1])
            if len(at):
                local = self.codes[at] % self.span
                cols = self.cols.take(at)
                out.append(block_of(i, local // self.n_step - 1, local % self.n_step, cols))
        return out

    @property
    def span(self) -> int:
        """Codes per node."""
        return self.n_core1 * self.n_step

    def cells(self) -> CodedView:
        """(node, core, step) -> counts, in code order."""
        names, n_step, n_core1 = self.names, self.n_step, self.n_core1
        where = {n: i for i, n in enumerate(names)}

        def decode(codes: np.ndarray) -> list[Any]:
            node = (codes // self.span).tolist()
            core = ((codes // n_step) % n_core1 - 1).tolist()
            step = (codes % n_step).tolist()
            return [(names[n], core_key(c), s) for n, c, s in zip(node, core, step, strict=True)]

        def encode(key: Any) -> int | None:
            if not (isinstance(key, tuple) and len(key) == 3):
                return None
            index, c, step = where.get(key[0]), _core_code(key[1]), _index(key[2])
            if index is None or c is None or step is None or step >= n_step:
                return None
            return (index * n_core1 + c) * n_step + step

        return CodedView(self.codes, self.cols, decode, encode)

    def by_node(self) -> CodedView:
        """Node name -> counts, in name order."""
        node = self.codes // self.span
        sums = group_sums(node, len(self.names), self.cols)
        present = np.flatnonzero(np.bincount(node, minlength=len(self.names)))
        order = sorted(present.tolist(), key=self.names.__getitem__)
        keys = [self.names[i] for i in order]
        where = {k: i for i, k in enumerate(keys)}
        return CodedView(np.arange(len(keys), dtype=np.int64), sums.take(np.asarray(order, int)),
                         lambda c: [keys[i] for i in c.tolist()], where.get)  # fmt: skip

    def by_step(self) -> CodedView:
        """Step -> counts, ascending."""
        step = self.codes % self.n_step
        sums = group_sums(step, self.n_step, self.cols)
        present = np.flatnonzero(np.bincount(step, minlength=self.n_step))
        return CodedView(present.astype(np.int64), sums.take(present),
                         lambda c: c.tolist(), _index)  # fmt: skip

    def by_core_step(self) -> CodedView:
        """(core, step) -> counts, host first, then by core and step."""
        n_step = self.n_step
        codes, cols = merge(self.codes % self.span, self.cols)

        def decode(c: np.ndarray) -> list[Any]:
            core, step = (c // n_step).tolist(), (c % n_step).tolist()
            return [(core_key(k - 1), s) for k, s in zip(core, step, strict=True)]

        def encode(key: Any) -> int | None:
            if not (isinstance(key, tuple) and len(key) == 2):
                return None
            c, s = _core_code(key[0]), _index(key[1])
            return None if c is None or s is None or s >= n_step else c * n_step + s

        return CodedView(codes, cols, decode, encode)


def by_core(core_step: CodedView, n_step: int) -> CodedView:
    """Core id -> counts (host first) from the (core, step) view."""
    codes, cols = merge(core_step.codes // n_step, core_step.columns)
    return CodedView(codes, cols, lambda c: [core_key(k - 1) for k in c.tolist()], _core_code)


def block_of(node: int, cores: Sequence[int] | np.ndarray, steps: Sequence[int] | np.ndarray,
             cols: Columns) -> Block:  # fmt: skip
    """A block with compact key columns."""
    core = np.asarray(cores, dtype=np.int64)
    narrow_core = core.astype(np.int32) if core.max(initial=0) < 2**31 else core
    return node, narrow_core, np.asarray(steps, dtype=np.int64).astype(np.int32), cols
