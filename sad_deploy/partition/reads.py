"""Exact per-axis read sets: which source positions each destination tile reads, axis by axis.

The interval hull of a dilated conv's kernel contains mostly positions the kernel skips, so a
fan-out or traffic count taken from hulls charges a source neuron to destination slices that
never read it. Here every op on a path gets a boolean read matrix per axis, R[o, q] = "output
position o reads input position q along this axis"; a tile's read set is the OR-product of
its positions' rows, composed along the path. A box's read set is the product of its
per-axis read sets (a conv's taps along H and W are independent), so per-axis masks give
exact (neuron, destination slice) counts; where one source reaches a group by several paths
the per-axis masks are OR-ed, a superset of the union (a safe upper bound).

Input-channel splitting (``Split``): part k of a group holds, for every synapse op of the
group, the input channels whose offset inside the op's channel group lies in
[bounds[k], bounds[k+1]) (balanced bounds); the group's direct terms (sources reached
without a synapse op) stay on part 0, the soma part.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sad_deploy.ir import Conv2d, Graph, Linear
from sad_deploy.partition.groups import NeuronGroup, Step, Term
from sad_deploy.partition.intervals import BACKWARD
from sad_deploy.partition.resources import step_ctx

#: Per axis, (tiles along the axis, source size along the axis) booleans.
Masks = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def part_bounds(channels: int, parts: int) -> tuple[int, ...]:
    """Balanced boundaries of ``parts`` contiguous channel ranges of ``channels``."""
    return tuple((k * channels) // parts for k in range(parts + 1))


@dataclass(frozen=True, slots=True)
class Split:
    """Part ``part`` of ``parts`` input-channel parts of a group (parts == 1: unsplit)."""

    parts: int = 1
    part: int = 0

    def bounds(self, channels: int) -> tuple[int, int]:
        """[lo, hi) of this part's channel offsets inside a channel group of ``channels``."""
        b = part_bounds(channels, self.parts)
        return b[self.part], b[self.part + 1]


def synapse_channels(graph: Graph, op_name: str) -> int:
    """Input channels per channel group of a synapse op (C_in / groups, or in_features)."""
    node = graph.node(op_name)
    shape = graph.params[node.op.weight].shape  # type: ignore[attr-defined]
    return int(shape[1])


def split_ops(group: NeuronGroup) -> tuple[str, ...]:
    """The synapse ops whose input channels a split divides (every synapse term)."""
    return tuple(t.value for t in group.terms if t.kind == "synapse")


def max_parts(graph: Graph, group: NeuronGroup) -> int:
    """The most parts a group can be split into (every part keeps >= 1 channel of each op)."""
    ops = split_ops(group)
    return min((synapse_channels(graph, o) for o in ops), default=1)


def _step_matrix(graph: Graph, step: Step, axis: int, split: Split | None) -> np.ndarray:
    """R[o, q] for one step of a path along ``axis`` (optionally restricted to a part)."""
    ctx = step_ctx(graph, step, axis)
    op = ctx.op
    n_out, n_in = ctx.out_view[axis], ctx.in_view[axis]
    o = np.arange(n_out, dtype=np.int64)
    if isinstance(op, Conv2d) and axis >= 2:
        k = axis - 2
        taps = np.arange(ctx.weight_shape[axis], dtype=np.int64) * op.dilation[k]
        pos = (o * op.stride[k] - op.padding[k])[:, None] + taps[None, :]
        rows = np.repeat(o, len(taps))
        ok = ((pos >= 0) & (pos < n_in)).ravel()
        mat = np.zeros((n_out, n_in), dtype=bool)
        mat[rows[ok], pos.ravel()[ok]] = True
        return mat
    lo, hi = BACKWARD[type(op)](ctx, o, o + 1)
    q = np.arange(n_in, dtype=np.int64)
    mat = (q[None, :] >= lo[:, None]) & (q[None, :] < hi[:, None])
    if split is not None and split.parts > 1 and axis == 1 and isinstance(op, Conv2d | Linear):
        per = n_in // op.groups if isinstance(op, Conv2d) else n_in
        lo_k, hi_k = split.bounds(per)
        offset = q % per
        mat &= ((offset >= lo_k) & (offset < hi_k))[None, :]
    return mat


def _compose(mask: np.ndarray, mat: np.ndarray) -> np.ndarray:
    """Boolean product: tile t reads q iff some position it reads at o has R[o, q]."""
    if mask.shape[1] < mat.shape[0]:  # a multiplexed batch: the group holds image 0 only
        mask = np.pad(mask, ((0, 0), (0, mat.shape[0] - mask.shape[1])))
    return (mask.astype(np.float32) @ mat.astype(np.float32)) > 0


def tile_masks(size: int, tile: int) -> np.ndarray:
    """(tiles, size): tile i covers positions [i * tile, (i + 1) * tile)."""
    q = np.arange(size)
    return (q[None, :] // tile) == np.arange(-(-size // tile))[:, None]


def in_part(term: Term, graph: Graph, split: Split) -> bool:
    """Whether a source term reaches part ``split.part`` (direct terms: the soma part only)."""
    through = any(isinstance(graph.node(s.node).op, Conv2d | Linear) for s in term.path)
    return through or split.part == 0


def path_masks(
    graph: Graph, term: Term, view: tuple[int, ...], tile: tuple[int, ...], split: Split
) -> Masks:
    """Per-axis masks of the source positions the tiles of ``tile`` read along ``term``."""
    out = []
    for axis in range(4):
        mask = tile_masks(view[axis], tile[axis])
        for step in term.path:
            mask = _compose(mask, _step_matrix(graph, step, axis, split))
        out.append(mask)
    return (out[0], out[1], out[2], out[3])


def source_masks(
    graph: Graph, group: NeuronGroup, tile: tuple[int, ...], split: Split
) -> dict[tuple[str, str], Masks]:
    """Per source (kind, value): the OR over its paths of the per-axis read masks."""
    found: dict[tuple[str, str], Masks] = {}
    for term in group.terms:
        if term.kind == "synapse" or not in_part(term, graph, split):
            continue
        masks = path_masks(graph, term, group.view, tile, split)
        key = (term.kind, term.value)
        if key in found:
            prev = found[key]
            masks = (
                prev[0] | masks[0],
                prev[1] | masks[1],
                prev[2] | masks[2],
                prev[3] | masks[3],
            )
        found[key] = masks
    return found


def overlap_counts(mask: np.ndarray, size: int, tile: int) -> np.ndarray:
    """(dest tiles, source tiles): source positions of each source tile a dest tile reads."""
    starts = np.arange(0, size, tile)
    mask = mask[:, :size]  # a multiplexed source keeps image 0 (its cores serve every image)
    if mask.shape[1] == 0:
        return np.zeros((mask.shape[0], len(starts)))
    return np.add.reduceat(mask.astype(np.float64), starts, axis=1)


def consumer_masks(
    graph: Graph, group: NeuronGroup, tile: tuple[int, int, int, int], parts: int
) -> dict[str, Masks]:
    """Per on-core source, the read masks of all of a group's slices (parts included).

    The parts of a tile are stacked as extra rows of the channel axis (a source channel
    reaches the one part that holds it); the other axes take the OR over parts, a superset.
    """
    per_part = [source_masks(graph, group, tile, Split(parts, k)) for k in range(parts)]
    out: dict[str, Masks] = {}
    for src in {s for masks in per_part for kind, s in masks if kind == "core"}:
        got = [m[("core", src)] for m in per_part if ("core", src) in m]
        n, c, h, w = (
            np.logical_or.reduce([g[0] for g in got]),
            np.concatenate([g[1] for g in got]),
            np.logical_or.reduce([g[2] for g in got]),
            np.logical_or.reduce([g[3] for g in got]),
        )
        out[src] = (n, c, h, w)
    return out
