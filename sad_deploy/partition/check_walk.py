"""The checker's own index maps: one slice's neurons walked back to the values they read.

Element by element (multi-indices, no intervals): glue ops map indices to their inputs, a
synapse op enumerates every connection (restricted to a part's input channels when the
slice's group is split), and the values outside the group are collected as sources.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from sad_deploy.ir import (
    LIF,
    Add,
    Affine,
    BatchNorm,
    Cast,
    Concat,
    Conv2d,
    Graph,
    Heaviside,
    Linear,
    Node,
    Pad,
    Slice,
    Sub,
    Upsample,
)
from sad_deploy.partition.placement import Placement

Idx = np.ndarray  # (k, rank) int64 multi-indices


def _same(node: Node, x: Idx, k: int, graph: Graph) -> Idx:
    shape = graph.meta(node.inputs[k]).shape
    out = x.copy()
    for a, s in enumerate(shape):
        if s == 1:
            out[:, a] = 0
    return out


def _pad(node: Node, x: Idx, k: int, graph: Graph) -> Idx:
    op = node.op
    assert isinstance(op, Pad)
    shape = graph.meta(node.inputs[0]).shape
    out = x - np.array([w[0] for w in op.widths])
    ok = ((out >= 0) & (out < np.array(shape))).all(axis=1)
    return out[ok]


def _slice(node: Node, x: Idx, k: int, graph: Graph) -> Idx:
    op = node.op
    assert isinstance(op, Slice)
    out = x.copy()
    out[:, op.axis] = op.start + x[:, op.axis] * op.step
    return out


def _concat(node: Node, x: Idx, k: int, graph: Graph) -> Idx:
    op = node.op
    assert isinstance(op, Concat)
    sizes = [graph.meta(v).shape[op.axis] for v in node.inputs]
    start = sum(sizes[:k])
    sel = (x[:, op.axis] >= start) & (x[:, op.axis] < start + sizes[k])
    out = x[sel].copy()
    out[:, op.axis] -= start
    return out


def _upsample(node: Node, x: Idx, k: int, graph: Graph) -> Idx:
    op = node.op
    assert isinstance(op, Upsample)
    shape_in = graph.meta(node.inputs[0]).shape
    parts = [x]
    for a in (2, 3):
        size_in, size_out = shape_in[a], node.meta.shape[a]
        r = 1.0 / op.scale[a - 2] if op.scale is not None else size_in / size_out
        nxt = []
        for p in parts:
            o = p[:, a].astype(np.float64)
            if op.mode == "nearest":
                cand = [np.floor(o * r)]
            else:
                if op.align_corners:
                    src = o * ((size_in - 1) / (size_out - 1) if size_out > 1 else 0.0)
                else:
                    src = np.maximum((o + 0.5) * r - 0.5, 0.0)
                cand = [np.floor(src), np.floor(src) + 1]
            for c in cand:
                q = p.copy()
                q[:, a] = np.minimum(c.astype(np.int64), size_in - 1)
                nxt.append(q)
        parts = nxt
    return np.concatenate(parts)


ELEMENTWISE = (BatchNorm, Affine, Cast, Add, Sub)
GLUE_MAPS = {Pad: _pad, Slice: _slice, Concat: _concat, Upsample: _upsample}


Range = tuple[int, int] | None  # the input-channel offsets a part holds (None: all)


def _conv_pairs(node: Node, out: Idx, graph: Graph, keep: Range = None) -> tuple[Idx, int]:
    """Input elements read by conv outputs ``out`` and the number of connections."""
    op = node.op
    assert isinstance(op, Conv2d)
    _, _, h_in, w_in = graph.meta(node.inputs[0]).shape
    o_ch, c_g, kh, kw = graph.params[op.weight].shape
    per_group = o_ch // op.groups
    chans = np.arange(c_g) if keep is None else np.arange(keep[0], keep[1])
    grids = np.meshgrid(np.arange(kh), np.arange(kw), chans, indexing="ij")
    u, v, c = (g.ravel() for g in grids)
    n = np.repeat(out[:, 0], len(u))
    ch = (out[:, 1] // per_group)[:, None] * c_g + c[None, :]
    hh = out[:, 2][:, None] * op.stride[0] - op.padding[0] + u[None, :] * op.dilation[0]
    ww = out[:, 3][:, None] * op.stride[1] - op.padding[1] + v[None, :] * op.dilation[1]
    ok = ((hh >= 0) & (hh < h_in) & (ww >= 0) & (ww < w_in)).ravel()
    idx = np.stack([n, ch.ravel(), hh.ravel(), ww.ravel()], axis=1)[ok]
    return idx, int(ok.sum())


def _linear_pairs(node: Node, out: Idx, graph: Graph, keep: Range = None) -> tuple[Idx, int]:
    f_in = graph.meta(node.inputs[0]).shape[-1]
    feats = np.arange(f_in) if keep is None else np.arange(keep[0], keep[1])
    rows = np.unique(out[:, :-1], axis=0)
    rep = np.repeat(rows, len(feats), axis=0)
    cols = np.tile(feats, len(rows))
    return np.concatenate([rep, cols[:, None]], axis=1), len(out) * len(feats)


class SliceWalk:
    """Walks one slice's neurons back through its group's folded nodes."""

    def __init__(
        self,
        graph: Graph,
        placement: Placement,
        group: str,
        bits: int,
        share: bool,
        part: tuple[int, dict[str, tuple[int, int]]] = (0, {}),
    ):
        self.graph = graph
        self.group = group
        self.owned = {n for n, g in placement.node_group.items() if g == group}
        self.routing = {n for n, g in placement.node_group.items() if g == "<routing>"}
        self.bits, self.share = bits, share
        self.part, self.ranges = part
        self.syn_bits = 0
        self.sources: dict[str, list[np.ndarray]] = defaultdict(list)

    def value(self, name: str, idx: Idx, behind_synapse: bool) -> None:
        """Record or walk through value ``name`` read at multi-indices ``idx``."""
        pairs_here = len(idx)
        shape = self.graph.meta(name).shape
        if len(idx):
            flat_all = np.unique(np.ravel_multi_index(tuple(idx.T), shape))
            idx = np.stack(np.unravel_index(flat_all, shape), axis=1)
        node = self.graph.get(name)
        inside = (
            node is not None
            and node.name != self.group
            and (node.name in self.owned or (node.name in self.routing))
        )
        if not inside or node is None or isinstance(node.op, LIF | Heaviside):
            if not behind_synapse and self.part > 0:
                return  # direct inputs live on the soma part
            flat = np.ravel_multi_index(tuple(idx.T), shape) if len(idx) else np.zeros(0, int)
            self.sources[name].append(np.asarray(flat, dtype=np.int64))
            if not behind_synapse:  # a direct connection: one synapse per (neuron, source)
                self.syn_bits += pairs_here * self.bits
            return
        op = node.op
        if isinstance(op, Conv2d | Linear):
            keep = self.ranges.get(node.name)
            if keep is None and self.part > 0:
                return  # an op that is not split stays whole on the soma part
            pairs = _conv_pairs if isinstance(op, Conv2d) else _linear_pairs
            read, count = pairs(node, idx, self.graph, keep)
            if self.share and isinstance(op, Conv2d):
                w = self.graph.params[op.weight].shape
                kept = w[1] if keep is None else keep[1] - keep[0]
                count = len(np.unique(idx[:, 1])) * kept * w[2] * w[3]
            self.syn_bits += count * self.bits
            self.value(node.inputs[0], read, True)
            return
        for k, name_in in enumerate(node.inputs):
            if isinstance(op, ELEMENTWISE):
                mapped = _same(node, idx, k, self.graph)
            else:
                mapped = GLUE_MAPS[type(op)](node, idx, k, self.graph)
            self.value(name_in, mapped, behind_synapse)
