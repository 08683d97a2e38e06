"""Sites from a Placement: element -> core maps, and the packets, hops and crossings of spikes.

Connectivity is structural (kernel footprints, groups, full linear fan-in; a zero weight is
still wired, as a routing table compiled from the layer shapes holds it). It is exact and
separable: the source elements that the neurons of one destination tile read, through the
group's dendritic path (glue and synapse ops, ``partition.groups``), are a product of one
boolean mask per (N, C, H, W) axis; each op maps output masks to input masks axis by axis
(``MASK_MAPS``). Inverting over every destination tile gives each source neuron its set of
destination cores; per spike and step:

    packets       = |dest cores|                      (at the source core)
    packets_in    = 1 per destination core            (at that core)
    intra_tile    = dest cores on the source's tile (same chip), the source core included
    hops_ew/ns    = XY (dimension-order) tile hops of the other packets: ``tile_hops`` on one
                    chip, global mesh distance (chip meshes side by side) across chips
    chip_crossings = ``chip_hops`` between the source and destination chips

A group split by input channel is read by each of its parts on that part's cores, the part's
synapse ops passing only the input channels it holds (``Keep``, ``walk_masks``): a spike goes
to the part that holds its channel, a direct input to the soma part (``tiles.router_dests``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from types import MappingProxyType

import numpy as np

from sad_deploy.errors import PartitionError, ProfileError
from sad_deploy.hwprofile import HardwareProfile
from sad_deploy.ir import (
    Add,
    Affine,
    BatchNorm,
    Cast,
    Concat,
    Conv2d,
    Graph,
    Linear,
    Node,
    Op,
    Pad,
    Slice,
    Sub,
    Upsample,
)
from sad_deploy.partition import Placement, SliceTable
from sad_deploy.partition.groups import Step
from sad_deploy.partition.intervals import view4

Masks = list[np.ndarray]
MaskFn = Callable[[Graph, Node, int, Masks], Masks]


def _in_view(graph: Graph, node: Node, index: int) -> tuple[int, int, int, int]:
    view = view4(graph.meta(node.inputs[index]).shape)
    if view is None:
        raise PartitionError(f"{node.where()}: routing needs rank-2 or rank-4 tensors")
    return view


def _elementwise(graph: Graph, node: Node, index: int, m: Masks) -> Masks:
    view = _in_view(graph, node, index)
    return [mk if n == len(mk) else np.array([mk.any()]) for mk, n in zip(m, view, strict=True)]


def _pad(graph: Graph, node: Node, index: int, m: Masks) -> Masks:
    op = node.op
    assert isinstance(op, Pad)
    view = _in_view(graph, node, index)
    out = []
    for a, mk in enumerate(m):
        before = op.widths[a][0] if a < len(op.widths) else 0
        out.append(mk[before : before + view[a]].copy())
    return out


def _slice(graph: Graph, node: Node, index: int, m: Masks) -> Masks:
    op = node.op
    assert isinstance(op, Slice)
    view = _in_view(graph, node, index)
    out = [mk.copy() for mk in m]
    full = np.zeros(view[op.axis], dtype=bool)
    full[op.start : op.stop : op.step] = m[op.axis]
    out[op.axis] = full
    return out


def _concat(graph: Graph, node: Node, index: int, m: Masks) -> Masks:
    op = node.op
    assert isinstance(op, Concat)
    sizes = [graph.meta(x).shape[op.axis] for x in node.inputs]
    lo = sum(sizes[:index])
    out = [mk.copy() for mk in m]
    out[op.axis] = m[op.axis][lo : lo + sizes[index]].copy()
    return out


def _upsample(graph: Graph, node: Node, index: int, m: Masks) -> Masks:
    op = node.op
    assert isinstance(op, Upsample)
    view = _in_view(graph, node, index)
    out = [m[0].copy(), m[1].copy()]
    for a in (2, 3):
        size_in, size_out = view[a], len(m[a])
        o = np.nonzero(m[a])[0].astype(np.float64)
        ratio = 1.0 / op.scale[a - 2] if op.scale is not None else size_in / size_out
        if op.mode == "nearest":
            src = [np.floor(o * ratio)]
        else:
            if op.align_corners:
                pos = o * ((size_in - 1) / (size_out - 1) if size_out > 1 else 0.0)
            else:
                pos = np.maximum((o + 0.5) * ratio - 0.5, 0.0)
            src = [np.floor(pos), np.floor(pos) + 1]
        mk = np.zeros(size_in, dtype=bool)
        for s in src:
            mk[np.minimum(s.astype(np.int64), size_in - 1)] = True
        out.append(mk)
    return out


def _conv2d(graph: Graph, node: Node, index: int, m: Masks) -> Masks:
    op = node.op
    assert isinstance(op, Conv2d)
    view = _in_view(graph, node, index)
    kernel = graph.params[op.weight].shape[2:]
    o_g, c_g = len(m[1]) // op.groups, view[1] // op.groups
    groups_hit = m[1].reshape(op.groups, o_g).any(axis=1)
    out = [m[0].copy(), np.repeat(groups_hit, c_g)]
    for k in range(2):
        o = np.nonzero(m[2 + k])[0]
        pos = (o[:, None] * op.stride[k] - op.padding[k]) + np.arange(kernel[k]) * op.dilation[k]
        pos = pos[(pos >= 0) & (pos < view[2 + k])]
        mk = np.zeros(view[2 + k], dtype=bool)
        mk[pos] = True
        out.append(mk)
    return out


def _linear(graph: Graph, node: Node, index: int, m: Masks) -> Masks:
    rank = len(node.meta.shape)
    feat = 1 if rank == 2 else 3
    view = _in_view(graph, node, index)
    out = [mk.copy() for mk in m]
    out[feat] = np.full(view[feat], bool(m[feat].any()))
    return out


#: Op type -> map of per-axis output masks to the masks of input ``index``.
MASK_MAPS: Mapping[type[Op], MaskFn] = {
    BatchNorm: _elementwise,
    Affine: _elementwise,
    Cast: _elementwise,
    Add: _elementwise,
    Sub: _elementwise,
    Pad: _pad,
    Slice: _slice,
    Concat: _concat,
    Upsample: _upsample,
    Conv2d: _conv2d,
    Linear: _linear,
}


Keep = Mapping[str, tuple[int, int]]
"""Synapse op -> the [lo, hi) input-channel offsets one part of a split group holds (absent:
every channel); offsets count inside the op's channel group (a linear's input features)."""

NO_KEEP: Keep = MappingProxyType({})


def _keep_channels(graph: Graph, node: Node, lo_hi: tuple[int, int], m: Masks) -> Masks:
    """Input masks of a synapse op restricted to the channels one part holds."""
    op = node.op
    if isinstance(op, Conv2d):
        axis, per = 1, len(m[1]) // op.groups
    else:
        axis = 1 if len(node.meta.shape) == 2 else 3
        per = len(m[axis])
    offset = np.arange(len(m[axis])) % per
    out = [mk.copy() for mk in m]
    out[axis] &= (offset >= lo_hi[0]) & (offset < lo_hi[1])
    return out


def walk_masks(graph: Graph, path: tuple[Step, ...], masks: Masks, keep: Keep = NO_KEEP) -> Masks:
    """Masks over the value at the end of ``path``, from masks over its start; a synapse op
    named in ``keep`` passes only the input channels of its range."""
    for step in path:
        node = graph.node(step.node)
        fn = MASK_MAPS.get(type(node.op))
        if fn is None:
            raise PartitionError(f"{node.where()}: {node.op.type_name} on a dendritic path")
        masks = fn(graph, node, step.index, masks)
        if node.name in keep:
            masks = _keep_channels(graph, node, keep[node.name], masks)
    return masks


def tile_masks(table: SliceTable, flat: int, shape: tuple[int, ...]) -> Masks:
    """Per-axis masks of tile ``flat`` over the (N, C, H, W) view of a per-step ``shape``."""
    view = view4(shape)
    assert view is not None
    out = []
    for a, (lo, hi) in enumerate(table.tile_box(flat)):
        mk = np.zeros(view[a], dtype=bool)
        if a == 0 and table.view[0] != view[0]:
            mk[:] = True  # batch time-multiplexed: the tile serves every image
        else:
            mk[lo:hi] = True
        out.append(mk)
    return out


def unique_inverse(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(a, return_inverse=True)`` of non-negative integers, in linear time where
    their range is dense (core ids: millions of entries over at most millions of cores)."""
    if not len(a):
        return a.copy(), np.zeros(0, dtype=np.int64)
    lo = int(a.min())
    span = int(a.max()) - lo + 1
    if span > 8 * len(a):  # sparse: the sort is cheaper than the mask
        keys, inverse = np.unique(a, return_inverse=True)
        return keys, inverse.reshape(-1)
    mask = np.zeros(span, dtype=bool)
    mask[a - lo] = True
    rank = np.cumsum(mask) - 1
    return np.flatnonzero(mask) + lo, rank[a - lo]


def flat_product(masks: Masks) -> np.ndarray:
    """Flat indices (row-major over the mask lengths) of the product set of ``masks``."""
    sizes = [len(m) for m in masks]
    parts = [np.nonzero(m)[0] for m in masks]
    flat = parts[0]
    for a in range(1, 4):
        flat = (flat[:, None] * sizes[a] + parts[a][None, :]).reshape(-1)
    return flat


class Geometry:
    """Per-pair routing costs between used cores."""

    def __init__(self, placement: Placement, profile: HardwareProfile) -> None:
        pos = placement.positions
        self.profile = profile
        self.order = np.argsort(pos.core, kind="stable")
        self.sorted = pos.core[self.order]
        self.chip, self.local, self.xyz = pos.chip, pos.local, pos.xyz
        free = profile.is_unconstrained
        self.tile = pos.local if free else np.array([profile.core_tile(int(c)) for c in pos.local])
        self.mesh = profile.chip.mesh.topology == "mesh2d"

    def _rows(self, cores: np.ndarray) -> np.ndarray:
        i = np.minimum(np.searchsorted(self.sorted, cores), len(self.sorted) - 1)
        if len(cores) and not np.array_equal(self.sorted[i], cores):
            raise PartitionError("a placed core is missing from the placement's positions")
        return self.order[i]

    def costs(self, src: np.ndarray, dst: np.ndarray) -> dict[str, np.ndarray]:
        """intra_tile, hops_ew, hops_ns, chip_crossings per (src core, dst core) pair."""
        a, b = self._rows(np.asarray(src)), self._rows(np.asarray(dst))
        same_chip = self.chip[a] == self.chip[b]
        intra = same_chip & (self.tile[a] == self.tile[b])
        d = np.abs(self.xyz[a] - self.xyz[b]) if self.mesh else np.zeros((len(a), 3), np.int64)
        ew = np.where(intra, 0, d[:, 0])
        ns = np.where(intra, 0, d[:, 1])
        cross = np.zeros(len(a), dtype=np.int64)
        other = np.flatnonzero(~same_chip)
        if len(other):
            n = int(self.chip.max()) + 1
            keys, inverse = np.unique(self.chip[a[other]] * n + self.chip[b[other]],
                                      return_inverse=True)  # fmt: skip
            hops = np.array([self._chip_hops(k // n, k % n) for k in keys.tolist()])
            cross[other] = hops[inverse.reshape(-1)]
        return {"intra": intra.astype(np.int64), "ew": ew, "ns": ns, "cross": cross}

    def _chip_hops(self, x: int, y: int) -> int:
        try:
            return max(self.profile.chip_hops(x, y), 1)
        except ProfileError:
            return 1  # chip mesh shape unknown: one link crossing
