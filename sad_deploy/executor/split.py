"""Per-core sums of per-element counts, as one small matrix product per axis.

A node's element -> tile assignment is separable (``tiles``): per axis a, coordinate c_a(i)
(-1 where no tile of the group holds position i), and the element's tile is the row-major
index of its coordinates, or tile 0 when any axis has none (the assignment the element-wise
walk gives: the last tile in flat order that holds it). Sums over tiles are therefore
``x`` contracted with one one-hot matrix G_a[d, i] = 1[c_a(i) = d] per axis, plus the
elements left over (tile 0). Synaptic events per destination tile of a conv need no
per-output tensor either (``conv_tile_events``):

    AC[d] = sum_{n,c,h,w} nz[n,c,h,w] G_0[d0,n] sum_{u,v} Wd[d1,c,u,v] A_h[d2,u,h] A_w[d3,v,w]

with Wd the non-zero weights from input channel c at tap (u, v) into output channels of
coordinate d1, and A_h[d2, u, h] = 1 when an output row of coordinate d2 reads row h at tap u
(applied as one gather-and-add per tap, ``_Taps``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from sad_deploy.counts import CountAccumulator
from sad_deploy.executor.tiles import _flat, _last, axis_masks, group_coords
from sad_deploy.ir import Conv2d, Graph
from sad_deploy.partition import NeuronGroup, SliceTable

_F32_EXACT = 2**24


def _along(x: torch.Tensor, axis: int, g: torch.Tensor) -> torch.Tensor:
    """Contract dim ``axis`` of x with the columns of g (rows: new coordinates)."""
    return torch.movedim(torch.movedim(x, axis, -1) @ g.T, -1, axis)


class Splitter:
    """Per-(core, step) sums of per-element counts of one node."""

    def __init__(self, coords: list[np.ndarray], table: SliceTable, numel: int) -> None:
        self.grid, self.view = table.grid, tuple(len(c) for c in coords)
        self.onehot = [
            torch.from_numpy((c[None, :] == np.arange(g)[:, None]).astype(np.float64))
            for c, g in zip(coords, table.grid, strict=True)
        ]
        self.identity = [
            bool(np.array_equal(c, np.arange(g))) for c, g in zip(coords, self.grid, strict=True)
        ]
        per_axis = [oh.sum(1).numpy() for oh in self.onehot]
        per_tile = np.einsum("a,b,c,d->abcd", *per_axis).reshape(-1)
        self.missing = numel - int(per_tile.sum())
        per_tile[0] += self.missing
        self.per_tile = per_tile.astype(np.int64)
        """Elements each tile holds (the ones no tile holds on tile 0)."""
        self.order = np.argsort([g / n for g, n in zip(self.grid, self.view, strict=True)])
        used = per_tile > 0
        self.cores = np.unique(table.cores[used])
        local = np.searchsorted(self.cores, table.cores)
        self.tile_local = torch.from_numpy(np.where(used, local, 0))
        sizes = np.bincount(local[used], weights=per_tile[used], minlength=len(self.cores))
        self.sizes = np.rint(sizes).astype(np.int64)

    @classmethod
    def of(cls, graph: Graph, node: str, table: SliceTable, group: NeuronGroup) -> Splitter | None:
        """The splitter of ``node`` in ``group`` (None: a node the group does not hold)."""
        shape = graph.meta(node).shape
        if node == table.group:
            return cls(group_coords(table, shape), table, graph.meta(node).numel)
        term = next((t for t in group.terms if t.value == node), None)
        if term is None:
            return None
        coords = [_last(m) for m in axis_masks(graph, table, term.path)]
        return cls(coords, table, graph.meta(node).numel)

    def tile_sums(self, x: torch.Tensor, max_value: int = 1) -> torch.Tensor:
        """(T, tiles) float64 sums of per-element counts x (T, ...) in [0, max_value].

        Step by step: the float copy of a whole official-size node's masks alone is GBs.
        """
        steps = x.shape[0]
        v = x.reshape(steps, *self.view)
        exact32 = max_value * v[0].numel() < _F32_EXACT
        dtype = torch.float32 if exact32 else torch.float64
        onehot = [g.to(dtype) for g in self.onehot]
        tiles = torch.stack([self._step_sums(v[t], onehot, dtype) for t in range(steps)])
        if self.missing:
            left = v.reshape(steps, -1).sum(1, dtype=torch.float64) - tiles.sum(1)
            tiles[:, 0] += left
        return tiles

    def _step_sums(self, v: torch.Tensor, onehot: list[torch.Tensor], dtype: torch.dtype
                   ) -> torch.Tensor:  # fmt: skip
        """(tiles,) float64 sums of one step's counts ``v`` (view shape)."""
        y = v if v.dtype == dtype else v.to(dtype)
        for a in self.order.tolist():
            if not self.identity[a]:
                y = _along(y, a, onehot[a])
        return y.reshape(-1).to(torch.float64)

    def to_cores(self, tiles: torch.Tensor) -> np.ndarray:
        """(T, cores) int64 from (T, tiles) sums."""
        out = torch.zeros(tiles.shape[0], len(self.cores), dtype=torch.float64)
        out.index_add_(1, self.tile_local, tiles)
        return np.rint(out.numpy()).astype(np.int64)

    def sums(self, x: torch.Tensor, max_value: int = 1) -> np.ndarray:
        """(T, cores) sums of per-element counts x (T, ...) in [0, max_value] (exact)."""
        return self.to_cores(self.tile_sums(x, max_value))

    def add(self, acc: CountAccumulator, node: str, start: int, steps: int,
            **values: np.ndarray) -> None:  # fmt: skip
        """Add (T, cores) arrays as cells of every used core and step."""
        n = len(self.cores)
        cores = np.tile(self.cores, steps)
        at = np.repeat(start + np.arange(steps), n)
        acc.add_block(node, cores, at, **{k: v.reshape(-1) for k, v in values.items()})


@dataclass(frozen=True, slots=True)
class _Taps:
    """Along one conv axis: for tap u, the outputs ``out_at[u]`` of a tile coordinate read the
    inputs ``read_at[u]``; their sums go to row ``slot[u]`` = coordinate * k + u."""

    k: int
    groups: int
    read_at: tuple[torch.Tensor, ...]
    slot: tuple[torch.Tensor, ...]

    @classmethod
    def of(cls, onehot: torch.Tensor, size_in: int, k: int, stride: int, pad: int, dil: int
           ) -> _Taps:  # fmt: skip
        g, size_out = onehot.shape
        held = onehot.sum(0) > 0
        coord = onehot.argmax(0)
        i = torch.arange(size_out)
        reads, slots = [], []
        for u in range(k):
            p = i * stride - pad + u * dil
            ok = held & (p >= 0) & (p < size_in)
            reads.append(p[ok])
            slots.append(coord[ok] * k + u)
        return cls(k, g, tuple(reads), tuple(slots))

    def sums(self, y: torch.Tensor, dim: int) -> torch.Tensor:
        """y with axis ``dim`` (inputs) replaced by the g * k (coordinate, tap) sums.

        An index_add per tap touches each output once; the 0/1 matrix product it replaces
        costs (tile coordinates) times more, which on a 4.6 M-core placement is most of a run.
        """
        shape = list(y.shape)
        shape[dim] = self.groups * self.k
        out = torch.zeros(shape, dtype=y.dtype)
        for read, slot in zip(self.read_at, self.slot, strict=True):
            out.index_add_(dim, slot, y.index_select(dim, read))
        return out


class ConvTileEvents:
    """Synaptic events per destination tile of one conv, from its input's non-zero mask.

    With ``channel_part`` (the input-channel part of each input channel, ``parts``), events
    are counted per (part, tile): Wd's rows are repeated per part, each keeping the columns of
    its own channels.
    """

    def __init__(self, op: Conv2d, weight: torch.Tensor, in_shape: tuple[int, ...],
                 split: Splitter, channel_part: torch.Tensor | None = None,
                 parts: int = 1) -> None:  # fmt: skip
        o_ch, c_g, kh, kw = weight.shape
        _, c_in, h, w = in_shape
        g0, g1, g2, g3 = split.onehot
        nz = (weight != 0).to(torch.float64).reshape(op.groups, o_ch // op.groups, c_g, kh, kw)
        wd = torch.einsum("dgo,gocuv->dgcuv", g1.reshape(-1, op.groups, o_ch // op.groups), nz)
        wd = wd.reshape(1, g1.shape[0], c_in, kh * kw)
        if channel_part is not None:
            own = channel_part[None, :] == torch.arange(parts)[:, None]  # (parts, c_in)
            wd = wd * own.to(torch.float64)[:, None, :, None]
        self.parts = wd.shape[0]
        self.wd = wd.reshape(self.parts * g1.shape[0], c_in * kh * kw)
        self.a_h = _Taps.of(g2, h, kh, op.stride[0], op.padding[0], op.dilation[0])
        self.a_w = _Taps.of(g3, w, kw, op.stride[1], op.padding[1], op.dilation[1])
        self.g0 = None if split.identity[0] else g0
        self.split = split

    def tiles(self, x: torch.Tensor) -> torch.Tensor:
        """(T, tiles) events of every step of held spikes x (T, N, C, H, W), covered only;
        (T, parts, tiles) when counted per part."""
        steps = x.shape[0]
        y = x != 0
        if self.g0 is not None:
            y = _along(y.to(torch.float64), 1, self.g0)
        n0 = y.shape[1]
        rows = y.flatten(0, 1)  # (T * n0, C, H, W): samples are independent
        # the per-tap sums are k_h * k_w times the input: a whole official-size batch at once
        # took ~12 GB, so samples go through in slices of bounded size
        per_row = 8 * rows.shape[1] * self.a_h.groups * self.a_h.k * self.a_w.groups * self.a_w.k
        size = max(1, TILE_SLICE_BYTES // max(per_row, 1))
        ac = torch.cat([self._row_events(rows[i : i + size]) for i in range(0, len(rows), size)])
        ac = ac.reshape(steps, n0, self.a_h.groups, self.a_w.groups, self.parts, -1)
        ac = ac.permute(0, 4, 1, 5, 2, 3)  # (T, parts, n0, g1, g2, g3)
        return ac.reshape(steps, -1) if self.parts == 1 else ac.reshape(steps, self.parts, -1)

    def _row_events(self, rows: torch.Tensor) -> torch.Tensor:
        """(R, g2, g3, parts * g1) events of R samples (R, C, H, W) of the non-zero mask."""
        r, c = rows.shape[:2]
        g2, kh, g3, kw = self.a_h.groups, self.a_h.k, self.a_w.groups, self.a_w.k
        y = self.a_w.sums(self.a_h.sums(rows.to(torch.float64), 2), 3)  # (R, C, g2*kh, g3*kw)
        y = y.reshape(r, c, g2, kh, g3, kw).permute(0, 2, 4, 1, 3, 5)
        return (y.reshape(r * g2 * g3, -1) @ self.wd.T).reshape(r, g2, g3, -1)


TILE_SLICE_BYTES = 1 << 28
"""Largest per-tap sum buffer one slice of samples in `ConvTileEvents.tiles` may allocate."""


def flat_index(split: Splitter) -> np.ndarray:
    """Tile of every element (flat), for tests: the assignment the sums use."""
    coords = [oh.argmax(0).numpy() for oh in split.onehot]
    held = [oh.sum(0).numpy() > 0 for oh in split.onehot]
    shape = [[-1 if b == a else 1 for b in range(4)] for a in range(4)]
    ok = np.ones(split.view, dtype=bool)
    for a in range(4):
        ok &= held[a].reshape(shape[a])
    tile = _flat([c.reshape(s) for c, s in zip(coords, shape, strict=True)], split.grid)
    return np.where(ok, tile, 0).reshape(-1)
