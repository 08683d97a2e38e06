"""Per-slice resources of a tiled neuron group: neurons, synapse memory, fan-in axons.

A tiling cuts a group's (N, C, H, W) tensor into a regular grid of boxes (tile sizes
``tile``; the last tile along an axis may be smaller). Every resource of a tile is a sum of
separable terms, scale * f_N[i] * f_C[j] * f_H[k] * f_W[l], with one factor array per axis:

* neurons: |box| (one term);
* synapses (one per connection): for a conv term with output box B (the conv outputs the
  tile's neurons read), |B_N| * |B_C| * (C_in / groups) * taps_H(B_H) * taps_W(B_W), where
  taps counts the kernel taps that land inside the input (padding excluded); a linear term
  |B_N| * |B_C| * F_in; a direct spike/host term (no synapse op) glue_taps * |box|;
* shared synapses (profile ``core.conv_weight_sharing``): a conv stores |B_C| * C_in/groups *
  kh * kw weights, whatever the spatial extent;
* fan-in axons: per source value, the hull of the boxes of that source over all paths.

With ``parts`` > 1 (input-channel splitting, see ``reads.Split``) the resources bound every
part of a tile at once: each synapse op keeps at most ceil(C/parts) of its input channels per
channel group, and the soma part (the worst one) adds the direct terms plus one input axon
and one stored synapse per neuron for each of the other parts' partial sums.

Since every factor is non-negative, max over tiles of a sum is at most the sum of the
per-term products of per-axis maxima (``Resource.bound``); ``Resource.grid`` is exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sad_deploy.hwprofile import HardwareProfile
from sad_deploy.ir import Conv2d, Graph, Linear
from sad_deploy.partition.groups import NeuronGroup, Step, Term
from sad_deploy.partition.intervals import (
    BACKWARD,
    AxisCtx,
    IntArray,
    Interval,
    conv_distinct,
    glue_taps,
    taps_prefix,
    view4,
)

Box = tuple[Interval, Interval, Interval, Interval]
Factors = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def tile_intervals(size: int, tile: int) -> Interval:
    """[lo, hi) of the tiles of one axis cut into pieces of ``tile``."""
    lo = np.arange(0, size, tile, dtype=np.int64)
    return lo, np.minimum(lo + tile, size)


def grid_box(view: tuple[int, ...], tile: tuple[int, ...]) -> Box:
    """The per-axis tile intervals of a tiling."""
    a, b, c, d = (tile_intervals(s, t) for s, t in zip(view, tile, strict=True))
    return (a, b, c, d)


def lengths(iv: Interval) -> np.ndarray:
    """Interval lengths (0 for empty)."""
    return np.maximum(iv[1] - iv[0], 0)


def step_ctx(graph: Graph, step: Step, axis: int) -> AxisCtx:
    """The context of a backward map for one step of a path."""
    node = graph.node(step.node)
    x = node.inputs[step.index]
    in_shape = graph.meta(x).shape
    in_view, out_view = view4(in_shape), view4(node.meta.shape)
    assert in_view is not None and out_view is not None
    offset = 0
    op = node.op
    axis_op = getattr(op, "axis", None)
    if isinstance(axis_op, int) and step.index > 0:
        views = [view4(graph.meta(v).shape) for v in node.inputs[: step.index]]
        offset = sum(v[axis_op] for v in views if v is not None)
    weight = getattr(op, "weight", None)
    wshape = tuple(graph.params[weight].shape) if isinstance(weight, str) else ()
    return AxisCtx(op, axis, step.index, in_view, out_view, len(in_shape), wshape, offset)


def propagate(graph: Graph, path: tuple[Step, ...], box: Box) -> Box:
    """Map a box of the group's neuron tensor back along ``path``."""
    return propagate_counted(graph, path, box)[0]


def propagate_counted(
    graph: Graph, path: tuple[Step, ...], box: Box, parts: int = 1
) -> tuple[Box, list[IntArray]]:
    """The box along ``path`` and, per axis, an upper bound on the elements actually read.

    Counts start at the box lengths; a conv recounts the distinct positions its kernel
    reads (exact for dilation), other ops keep min(count * taps, length) (an op maps each
    output to at most ``taps`` inputs per axis: 2 for bilinear, else 1). With ``parts`` > 1 a
    synapse op's input channels count at most ceil(per group / parts) per channel group.
    """
    out = list(box)
    counts = [lengths(iv) for iv in box]
    for step in path:
        op = graph.node(step.node).op
        rule = BACKWARD[type(op)]
        for axis in range(4):
            lo, hi = out[axis]
            ctx = step_ctx(graph, step, axis)
            out[axis] = rule(ctx, lo, hi)
            new_len = lengths(out[axis])
            if isinstance(op, Conv2d) and axis >= 2:
                k = axis - 2
                distinct = conv_distinct(
                    lo,
                    hi,
                    ctx.in_view[axis],
                    ctx.weight_shape[axis],
                    op.stride[k],
                    op.padding[k],
                    op.dilation[k],
                )
                counts[axis] = np.minimum(distinct, new_len)
            elif isinstance(op, Conv2d | Linear):
                counts[axis] = new_len
                if axis == 1 and parts > 1:
                    per = ctx.in_view[1] // (op.groups if isinstance(op, Conv2d) else 1)
                    counts[axis] = np.minimum(new_len, (new_len // per) * -(-per // parts))
            else:
                taps = 2 if glue_taps(op) > 1 and axis >= 2 else 1
                counts[axis] = np.minimum(counts[axis] * taps, new_len)
    return (out[0], out[1], out[2], out[3]), counts


def source_key(term: Term) -> tuple[str, str]:
    """(kind, value) of a source term: fan-in is counted once per source element."""
    return (term.kind, term.value)


def hull_counts(boxes: list[Box], counts: list[list[IntArray]]) -> list[IntArray]:
    """Per axis: min(sum of the terms' counts, hull length), a bound on the union's extent."""
    hb = hull(boxes)
    out = []
    for axis in range(4):
        total = np.sum([c[axis] for c in counts], axis=0)
        out.append(np.minimum(total, lengths(hb[axis])))
    return out


def hull(boxes: list[Box]) -> Box:
    """Per-axis hull of boxes, ignoring empty intervals (a superset of their union)."""
    out: list[Interval] = []
    for axis in range(4):
        los = np.stack([b[axis][0] for b in boxes])
        his = np.stack([b[axis][1] for b in boxes])
        full = his > los
        big = np.iinfo(np.int64).max
        lo = np.where(full, los, big).min(axis=0)
        hi = np.where(full, his, -1).max(axis=0)
        empty = hi < 0
        out.append((np.where(empty, 0, lo), np.where(empty, 0, hi)))
    return (out[0], out[1], out[2], out[3])


@dataclass(frozen=True, slots=True)
class Resource:
    """A sum of separable terms: sum_k scale_k * outer(f_N, f_C, f_H, f_W)."""

    terms: tuple[tuple[float, Factors], ...]

    def grid(self) -> np.ndarray:
        """The exact value for every tile, shape (tiles_N, tiles_C, tiles_H, tiles_W)."""
        total: np.ndarray | None = None
        for scale, f in self.terms:
            v = scale * np.einsum("i,j,k,l->ijkl", *(x.astype(np.float64) for x in f))
            total = v if total is None else total + v
        return np.zeros((1, 1, 1, 1)) if total is None else total

    def bound(self) -> float:
        """An upper bound on the largest tile (sum of per-axis-max products)."""
        return float(sum(s * np.prod([float(x.max(initial=0)) for x in f]) for s, f in self.terms))

    def total(self) -> float:
        """The sum over all tiles."""
        return float(sum(s * np.prod([float(x.sum()) for x in f]) for s, f in self.terms))


@dataclass(frozen=True, slots=True)
class GroupResources:
    """Per-tile resources of one tiling of a group."""

    neurons: Resource
    synapses: Resource
    syn_bits: Resource
    fanin: Resource
    hulls: dict[tuple[str, str], Box]
    counts: dict[tuple[str, str], list[IntArray]]


def _conv_factors(
    graph: Graph, term: Term, box: Box, shared: bool, parts: int = 1
) -> tuple[float, Factors]:
    node = graph.node(term.value)
    op = node.op
    x_meta = graph.meta(node.inputs[0])
    n_len, c_len = lengths(box[0]), lengths(box[1])
    if isinstance(op, Linear):
        f_in = float(-(-x_meta.shape[-1] // parts))
        return f_in, (n_len, c_len, lengths(box[2]), lengths(box[3]))
    assert isinstance(op, Conv2d)
    w = graph.params[op.weight].shape
    c_in_g = float(-(-w[1] // parts))
    if shared:
        on = [(lengths(b) > 0).astype(np.int64) for b in box]
        return c_in_g * w[2] * w[3], (on[0], c_len, on[2], on[3])
    taps: list[IntArray] = []
    for k in range(2):
        size_out, size_in = node.meta.shape[2 + k], x_meta.shape[2 + k]
        pre = taps_prefix(size_out, size_in, w[2 + k], op.stride[k], op.padding[k], op.dilation[k])
        lo, hi = box[2 + k]
        taps.append(
            np.where(hi > lo, pre[np.clip(hi, 0, size_out)] - pre[np.clip(lo, 0, size_out)], 0)
        )
    return c_in_g, (n_len, c_len, taps[0], taps[1])


def _path_taps(graph: Graph, path: tuple[Step, ...]) -> int:
    taps = 1
    for step in path:
        taps *= glue_taps(graph.node(step.node).op)
    return taps


def _synapse_terms(
    graph: Graph, term: Term, box: Box, sharing: bool, parts: int
) -> tuple[tuple[float, Factors], tuple[float, Factors]]:
    """(synapses, stored synapses) of one synapse term: a shared conv stores only its weights."""
    synapses = _conv_factors(graph, term, box, False, parts)
    if sharing and isinstance(graph.node(term.value).op, Conv2d):
        return synapses, _conv_factors(graph, term, box, True, parts)
    return synapses, synapses


def _dendrite_terms(
    graph: Graph, group: NeuronGroup, box: Box, sharing: bool, parts: int, neuron_f: Factors
) -> tuple[
    list[tuple[float, Factors]],
    list[tuple[float, Factors]],
    dict[tuple[str, str], list[Box]],
    dict[tuple[str, str], list[list[IntArray]]],
]:
    """Synapse and stored-synapse terms, and per source value its boxes and per-axis counts.

    A term with none of the group's synapse ops on its path (a direct spike or host input)
    adds its path's glue_taps synapses per neuron (module docstring).
    """
    syn: list[tuple[float, Factors]] = []
    mem: list[tuple[float, Factors]] = []
    by_source: dict[tuple[str, str], list[Box]] = {}
    by_count: dict[tuple[str, str], list[list[IntArray]]] = {}
    through_synapse = {t.value for t in group.terms if t.kind == "synapse"}
    for term in group.terms:
        tbox, tcount = propagate_counted(graph, term.path, box, parts)
        if term.kind == "synapse":
            synapses, stored = _synapse_terms(graph, term, tbox, sharing, parts)
            syn.append(synapses)
            mem.append(stored)
            continue
        by_source.setdefault(source_key(term), []).append(tbox)
        by_count.setdefault(source_key(term), []).append(tcount)
        if not any(s.node in through_synapse for s in term.path):
            taps = float(_path_taps(graph, term.path))
            syn.append((taps, neuron_f))
            mem.append((taps, neuron_f))
    return syn, mem, by_source, by_count


def group_resources(
    graph: Graph,
    group: NeuronGroup,
    tile: tuple[int, int, int, int],
    bits: int,
    sharing: bool,
    parts: int = 1,
    box: Box | None = None,
) -> GroupResources:
    """Neurons, synapses, synapse bits and fan-in of every tile of ``group`` cut by ``tile``.

    With ``parts`` > 1 the values bound every input-channel part of a tile (module docstring).
    ``box`` replaces the tiles by any per-axis intervals (every value is elementwise along
    each axis, so the tiles of several tilings can be evaluated at once).
    """
    if box is None:
        box = grid_box(group.view, tile)
    neuron_f: Factors = (lengths(box[0]), lengths(box[1]), lengths(box[2]), lengths(box[3]))
    syn, mem, by_source, by_count = _dendrite_terms(graph, group, box, sharing, parts, neuron_f)
    hulls = {key: hull(boxes) for key, boxes in by_source.items()}
    counts = {key: hull_counts(by_source[key], by_count[key]) for key in by_source}
    fanin = [(1.0, tuple(c)) for c in counts.values()]
    if parts > 1:  # the soma part receives the other parts' partial sums, one axon each
        fanin.append((float(parts - 1), neuron_f))
        syn.append((float(parts - 1), neuron_f))
        mem.append((float(parts - 1), neuron_f))
    return GroupResources(
        neurons=Resource(((1.0, neuron_f),)),
        synapses=Resource(tuple(syn)),
        syn_bits=Resource(tuple((s * bits, f) for s, f in mem)),
        fanin=Resource(tuple((s, (f[0], f[1], f[2], f[3])) for s, f in fanin)),
        hulls=hulls,
        counts=counts,
    )


def bits_per_synapse(profile: HardwareProfile) -> int:
    """Bits one stored synapse takes: core.bits_per_synapse, else the weight width, else 8."""
    cap = profile.capacity(0)
    if cap.bits_per_synapse is not None:
        return cap.bits_per_synapse
    wb = profile.numerics.weight_bits
    return int(wb.v) if wb is not None else 8
