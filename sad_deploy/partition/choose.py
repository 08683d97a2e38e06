"""Choosing each group's tile (and input-channel parts) under a strategy.

* ``optimized``: tile sizes t = ceil(size / m) along C, H and W (balanced cuts); among the
  feasible candidates within 2 % (or one core) of the fewest cores, the one receiving the
  fewest spike packets (rate-weighted (neuron, destination slice) pairs) wins. The cores
  counted include the producers' share the tiling forces: every (neuron, destination slice)
  pair is a fan-out edge of a producer core, so a tiling with P pairs needs at least
  P / max_fanout_edges producer cores (fine consumer tiles starve their producers); the
  part beyond the producer's own neuron and memory cores is added. A guest-shaped tile
  (fan-out bound, light in neurons, memory and fan-in) is re-chosen within
  ``GUEST_FANOUT`` of the fan-out edges, so that the packer can put it on the core of a
  layer with a few edges of its own (``pack``).
* ``sequential``: consecutive neurons in row-major order fill each core (PACMAN-style fixed
  atoms per core), cut at row ends: tiles (1, 1, 1, n), then whole rows (1, 1, k, W), then whole
  planes (1, m, H, W); the largest fitting n.

Input-channel splitting (chips with graded spikes only): each tile is split into ``parts``
cores by input channels (``reads.Split``); the soma part integrates the others' partial sums,
which arrive as graded spikes. It is used when not even one neuron of a group fits a core
(its fan-in or synapse memory exceeds the core's): the fewest parts that fit one neuron are
tried, and a few more (more parts allow larger spatial tiles). The optimized strategy also
tries 2, 3, 4, 6 and 8 parts where the unsplit tiling starves its producers of fan-out
edges (fewer synapses per neuron let a core take more output channels, so each producer
neuron reaches fewer cores) or leaves more than 3 % of the group's cores beyond its floor
(memory-bound layers whose whole number of neurons per core leaves memory unused). The
fewest cores (slices plus producers' extra) win, then the fewest packets, partial sums
included. A partial part sends one edge per neuron to one core (the soma's), so a split
also needs neurons per tile <= fan-out edges, and its partial sums must fit the graded
payload (``width``): parts whose sums are too wide are skipped. Sequential fill splits only
when it must, into the fewest parts.
"""

from __future__ import annotations

import math

import numpy as np

from sad_deploy.ir import Graph
from sad_deploy.partition.groups import NeuronGroup
from sad_deploy.partition.reads import max_parts, split_ops, synapse_channels
from sad_deploy.partition.split import (
    RESOURCES,
    AxisStats,
    SplitContext,
    axis_candidates,
    axis_stats,
    combine,
    fits,
    group_floor,
    tile_bounds,
)
from sad_deploy.partition.width import fits_width, split_bits


def _producer_cores(group: NeuronGroup, stats: list[AxisStats], ctx: SplitContext) -> np.ndarray:
    """Producer cores a tiling forces beyond what the producers need anyway.

    Every (source neuron, destination slice) pair is a fan-out edge of the source's core, so
    P pairs from one producer need P / max_fanout_edges of its cores; its own neurons and
    synapse memory already pay for ``allowance`` of them.
    """
    shape = tuple(len(s.sizes) for s in stats)
    if not math.isfinite(ctx.limits.fanout):
        return np.zeros(shape)
    sources = list(dict.fromkeys(t.value for t in group.terms if t.kind == "core"))
    extra = np.zeros(shape)
    for k, src in enumerate(sources):
        pairs = np.ones(shape)
        for a, st in enumerate(stats):
            view = [1] * len(stats)
            view[a] = len(st.sizes)
            pairs = pairs * st.sums["in_pairs"][k].reshape(view)
        extra += np.maximum(0.0, pairs / ctx.limits.fanout - ctx.allowance.get(src, 0.0))
    return extra


def _sequential_tile(
    graph: Graph, group: NeuronGroup, ctx: SplitContext, parts: int = 1
) -> tuple[int, ...] | None:
    """The largest row-major run of neurons that fits (binary search per family)."""
    _, c, h, w = group.view
    families = [
        (c, lambda m: (1, m, h, w)),
        (h, lambda k: (1, 1, k, w)),
        (w, lambda n: (1, 1, 1, n)),
    ]
    for size, make in families:
        if not fits(tile_bounds(graph, group, make(1), ctx, parts), ctx.limits):
            continue
        lo, hi = 1, size
        while lo < hi:
            mid = (lo + hi + 1) // 2
            if fits(tile_bounds(graph, group, make(mid), ctx, parts), ctx.limits):
                lo = mid
            else:
                hi = mid - 1
        return tuple(make(lo))
    return None


#: The share of fan-out edges a guest-shaped slice may use (``_guest_shaped``), leaving room
#: for a host slice's own edges (a partial part of a split tile: one per neuron, usually a
#: few hundred), so the packer can put it on another layer's core (``pack``).
GUEST_FANOUT = 0.95

Choice = tuple[tuple[int, ...], float, float, float]  # (tile, cores, producer cores, packets)


def _optimized_tile(
    graph: Graph, group: NeuronGroup, ctx: SplitContext, parts: int = 1, fanout: float = 1.0
) -> Choice | None:
    """The balanced tile with (nearly) the fewest cores and the fewest incoming packets,
    using at most ``fanout`` of the fan-out edges."""
    _, c, h, w = group.view
    whole = (1, c, h, w)
    if fits(tile_bounds(graph, group, whole, ctx, parts), ctx.limits):
        return whole, float(parts), 0.0, 0.0
    stats = [axis_stats(graph, group, 0, [1], ctx, parts)]
    stats += [
        axis_stats(graph, group, a, axis_candidates(group.view[a]), ctx, parts) for a in (1, 2, 3)
    ]
    ok = np.ones(tuple(len(s.sizes) for s in stats), dtype=bool)
    for name in RESOURCES:
        share = fanout if name == "fanout" else 1.0
        ok &= combine(stats, name, "max") <= share * ctx.limits.get(name)
    if parts > 1:
        ok &= combine(stats, "neurons", "max") <= ctx.limits.fanout
    if not ok.any():
        return None
    grids = [np.array([-(-group.view[a] // t) for t in s.sizes]) for a, s in enumerate(stats)]
    cores = parts * np.einsum("i,j,k,l->ijkl", *grids).astype(np.float64)
    packets = combine(stats, "in_packets", "sum")
    extra = _producer_cores(group, stats, ctx)
    total = cores + extra
    best = total[ok].min()
    near = ok & (total <= max(best * 1.02, best + 1))
    score = np.where(near, packets + 1e-9 * total, np.inf)
    idx = np.unravel_index(int(np.argmin(score)), score.shape)
    tile = tuple(int(stats[a].sizes[i]) for a, i in enumerate(idx))
    return tile, float(cores[idx]), float(extra[idx]), float(packets[idx])


def psum_bits(graph: Graph, group: NeuronGroup, ctx: SplitContext, parts: int) -> int:
    """Bits of the widest partial sum of ``group`` split into ``parts`` (``width``)."""
    ops = split_ops(group)
    return split_bits(graph, ops, [synapse_channels(graph, o) for o in ops], parts, ctx.psum)


def width_ok(graph: Graph, group: NeuronGroup, ctx: SplitContext, parts: int) -> bool:
    """Whether the graded spikes carry the partial sums of ``parts`` parts exactly."""
    return ctx.psum.bits is None or fits_width(psum_bits(graph, group, ctx, parts), ctx.psum)


def fewest_parts(
    graph: Graph, group: NeuronGroup, ctx: SplitContext, check_width: bool = True
) -> int | None:
    """The fewest input-channel parts (>= 2) with which one neuron fits (and, with
    ``check_width``, whose partial sums the graded spikes carry); None if none does."""
    if not ctx.graded:
        return None
    one = (1, 1, 1, 1)
    for parts in range(2, max_parts(graph, group) + 1):
        bounds = tile_bounds(graph, group, one, ctx, parts)
        if fits(bounds, ctx.limits):
            if check_width and not width_ok(graph, group, ctx, parts):
                continue  # more parts hold fewer channels each: narrower sums
            return parts
        over = {r for r in RESOURCES if bounds[r] > ctx.limits.get(r)}
        if not over & {"fanin", "syn_bits"}:  # what is left over no split can shrink
            return None
    return None


def _wasteful(graph: Graph, group: NeuronGroup, ctx: SplitContext, got: Choice) -> bool:
    """Whether an unsplit choice starves producers or leaves > 3 % (and 64 cores) unused."""
    if got[2] > 0.1 * got[1]:
        return True
    floor = group_floor(graph, group, ctx.limits, ctx.bits, ctx.sharing)
    return got[1] + got[2] > 1.03 * floor + 64


def _best(group: NeuronGroup, found: list[tuple[Choice, int]]) -> tuple[tuple[int, ...], int]:
    """Fewest cores, producers' included (2 % slack), then fewest packets, partial sums
    counted as one packet per neuron, part and step."""
    least = min(got[1] + got[2] for got, _ in found)
    near = [c for c in found if c[0][1] + c[0][2] <= max(least * 1.02, least + 1)]
    got, parts = min(near, key=lambda c: c[0][3] + (c[1] - 1) * group.neurons)
    return got[0], parts


def _optimized_choice(
    graph: Graph, group: NeuronGroup, ctx: SplitContext
) -> tuple[tuple[int, ...], int] | None:
    """Unsplit when that fits without starving producers; else the best of a few splits.

    A split tile holds fewer synapses per neuron, so it takes more output channels per core,
    and every producer neuron reaches fewer destination cores; in a memory-bound layer
    whose balanced tiles leave memory unused (a whole number of neurons per core), a few
    parts let tiles span more positions and fill the memory better.
    """
    found: list[tuple[Choice, int]] = []
    got = _optimized_tile(graph, group, ctx)
    if got is not None:
        found.append((got, 1))
    tries: list[int] = []
    if got is None:
        least = fewest_parts(graph, group, ctx)
        if least is not None:
            tries = [least, least + 1, least + 2, 2 * least, 4 * least]
    elif ctx.graded and _wasteful(graph, group, ctx, got):
        tries = [2, 3, 4, 6, 8]
    found += _splits(graph, group, ctx, tries)
    if not found:
        return None
    tile, parts = _best(group, found)
    t4 = (tile[0], tile[1], tile[2], tile[3])
    if parts == 1 and _guest_shaped(tile_bounds(graph, group, t4, ctx), ctx):
        roomy = _optimized_tile(graph, group, ctx, 1, GUEST_FANOUT)
        if roomy is not None and roomy[1] <= 1.1 * _cores(group, tile):
            return roomy[0], 1
    return tile, parts


def _splits(
    graph: Graph, group: NeuronGroup, ctx: SplitContext, tries: list[int]
) -> list[tuple[Choice, int]]:
    """The best tile for each number of parts in ``tries`` (ascending) whose partial sums fit
    the graded spikes; stops once a split needs 5 % more cores than the best so far (more
    parts only add partial-sum synapses and cores from there)."""
    top = max_parts(graph, group)
    out: list[tuple[Choice, int]] = []
    best = math.inf
    for parts in sorted({p for p in tries if p <= top and width_ok(graph, group, ctx, p)}):
        split = _optimized_tile(graph, group, ctx, parts)
        if split is None:
            continue
        out.append((split, parts))
        total = split[1] + split[2]
        if total > 1.05 * best:
            break
        best = min(best, total)
    return out


def _cores(group: NeuronGroup, tile: tuple[int, ...]) -> int:
    return math.prod(-(-s // t) for s, t in zip(group.view, tile, strict=True))


def _guest_shaped(bounds: dict[str, float], ctx: SplitContext) -> bool:
    """Fan-out bound and light in the rest: a slice that can ride on another layer's core."""
    lim = ctx.limits
    light = all(bounds[r] <= 0.25 * lim.get(r) for r in ("neurons", "syn_bits", "fanin"))
    return light and math.isfinite(lim.fanout) and bounds["fanout"] > 0.5 * lim.fanout


def _sequential_choice(
    graph: Graph, group: NeuronGroup, ctx: SplitContext
) -> tuple[tuple[int, ...], int] | None:
    """The row-major fill, split by the fewest parts when one neuron does not fit."""
    tile = _sequential_tile(graph, group, ctx)
    if tile is not None:
        return tile, 1
    least = fewest_parts(graph, group, ctx)
    tile = None if least is None else _sequential_tile(graph, group, ctx, least)
    return None if tile is None or least is None else (tile, least)


def choose_tile(
    graph: Graph, group: NeuronGroup, ctx: SplitContext, strategy: str
) -> tuple[tuple[int, int, int, int], int] | None:
    """(tile, parts) of ``group`` under ``strategy``; None when no split fits one neuron."""
    got = _optimized_choice(graph, group, ctx) if strategy == "optimized" else None
    if got is None:
        got = _sequential_choice(graph, group, ctx)
    if got is None:
        return None
    tile, parts = got
    return (tile[0], tile[1], tile[2], tile[3]), parts
