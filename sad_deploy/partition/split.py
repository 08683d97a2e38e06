"""Choosing a tiling for every neuron group so that each tile fits one core.

Groups are tiled in reverse topological order, so a group's consumers are already tiled and
its fan-out (core-to-core output edges: for each neuron, one per destination slice) is known
for every candidate tile. Tiles never span the batch axis (N).

How a tile is chosen per strategy, and input-channel splitting: ``choose``.

Candidates are screened with ``Resource.bound`` (an upper bound on the largest tile), so any
chosen tiling fits.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from sad_deploy.hwprofile import HardwareProfile
from sad_deploy.ir import Graph
from sad_deploy.partition.groups import NeuronGroup
from sad_deploy.partition.reads import Masks
from sad_deploy.partition.resources import (
    Box,
    bits_per_synapse,
    grid_box,
    group_resources,
    tile_intervals,
)
from sad_deploy.partition.width import PartialSumFormat

RESOURCES = ("neurons", "syn_bits", "fanin", "fanout", "dests")


@dataclass(frozen=True, slots=True)
class Limits:
    """Per-core limits as floats (inf = unconstrained); the smallest core on uneven chips."""

    neurons: float
    syn_bits: float
    fanin: float
    fanout: float
    dests: float

    def get(self, name: str) -> float:
        """The limit of resource ``name``."""
        return float(getattr(self, name))


def core_limits(profile: HardwareProfile) -> Limits:
    """The binding (smallest) per-core limits of a profile."""
    if profile.is_unconstrained:
        return Limits(*(math.inf,) * 5)
    n_cores = profile.cores_per_chip or 1
    per = [profile.capacity(i) for i in range(n_cores if profile.core.per_core else 1)]

    def lim(values: list[int | None]) -> float:
        known = [v for v in values if v is not None]
        return float(min(known)) if known else math.inf

    return Limits(
        neurons=lim([c.neurons for c in per]),
        syn_bits=lim([c.synapse_mem_bits for c in per]),
        fanin=lim([c.fanin_axons for c in per]),
        fanout=lim([c.fanout_edges for c in per]),
        dests=lim([c.dest_cores for c in per]),
    )


@dataclass(frozen=True, slots=True)
class Consumer:
    """The exact per-axis read masks of one consumer slice set (one part) of this group."""

    masks: Masks


def _out_factors(consumer: Consumer, axis: int, size: int, t: int) -> tuple[np.ndarray, np.ndarray]:
    """Per source tile along ``axis``: (neuron, slice) pairs read and slices reading it."""
    mask = consumer.masks[axis][:, :size]
    starts = np.arange(0, size, t)
    if mask.shape[0] == 0:
        return np.zeros(len(starts)), np.zeros(len(starts))
    pairs = np.add.reduceat(mask.sum(axis=0).astype(np.float64), starts)
    count = np.logical_or.reduceat(mask, starts, axis=1).sum(axis=0).astype(np.float64)
    return pairs, count


def axis_candidates(size: int, cap: int = 64) -> list[int]:
    """Balanced tile sizes ceil(size / m), at most ``cap`` of them (geometric in m)."""
    values = sorted({-(-size // m) for m in range(1, size + 1)}, reverse=True)
    if len(values) <= cap:
        return values
    idx = np.unique(np.geomspace(1, len(values), cap).astype(int) - 1)
    return [values[i] for i in idx]


@dataclass(frozen=True, slots=True)
class AxisStats:
    """For one axis and candidate sizes: per-resource per-term (max, sum) factor tables."""

    sizes: list[int]
    maxes: dict[str, np.ndarray]  # resource -> (terms, candidates)
    sums: dict[str, np.ndarray]
    scales: dict[str, np.ndarray]  # resource -> (terms,)


def _terms_of(
    graph: Graph,
    group: NeuronGroup,
    tile: tuple[int, int, int, int],
    ctx: SplitContext,
    parts: int = 1,
) -> dict[str, list[tuple[float, tuple[np.ndarray, ...]]]]:
    box = grid_box(group.view, tile)
    return _terms_box(graph, group, box, [[t] for t in tile], ctx, parts)


def _terms_box(
    graph: Graph,
    group: NeuronGroup,
    box: Box,
    cuts: list[list[int]],
    ctx: SplitContext,
    parts: int,
) -> dict[str, list[tuple[float, tuple[np.ndarray, ...]]]]:
    """Resource terms of the tiles in ``box``: per axis, the tiles of each size in
    ``cuts[axis]`` one after another (every resource is elementwise along each axis)."""
    res = group_resources(graph, group, (1, 1, 1, 1), ctx.bits, ctx.sharing, parts, box=box)
    out: dict[str, list[tuple[float, tuple[np.ndarray, ...]]]] = {
        "neurons": list(res.neurons.terms),
        "syn_bits": list(res.syn_bits.terms),
        "fanin": list(res.fanin.terms),
        "in_packets": [],
        "in_pairs": [],
        "fanout": [],
        "dests": [],
    }
    for key, cnt in res.counts.items():
        if key[0] == "core":
            rate = ctx.rates.get(key[1], ctx.default_rate)
            out["in_packets"].append((rate, tuple(cnt)))
            out["in_pairs"].append((1.0, tuple(cnt)))
    for cons in ctx.consumers.get(group.name, []):
        pairs = [[_out_factors(cons, a, group.view[a], t) for t in cuts[a]] for a in range(4)]
        out["fanout"].append((1.0, tuple(np.concatenate([p for p, _ in f]) for f in pairs)))
        out["dests"].append((1.0, tuple(np.concatenate([c for _, c in f]) for f in pairs)))
    return out


@dataclass(frozen=True, slots=True)
class SplitContext:
    """Everything tiling a group needs besides the group."""

    limits: Limits
    bits: int
    sharing: bool
    rates: Mapping[str, float]
    default_rate: float
    consumers: Mapping[str, list[Consumer]]
    graded: bool = False
    #: per producer group, the cores it needs anyway (neurons, memory) over its consumers
    allowance: Mapping[str, float] = field(default_factory=dict)
    #: the graded payload that must carry an input-channel split's partial sums
    psum: PartialSumFormat = field(default_factory=lambda: PartialSumFormat(None))


def axis_stats(
    graph: Graph,
    group: NeuronGroup,
    axis: int,
    sizes: list[int],
    ctx: SplitContext,
    parts: int = 1,
) -> AxisStats:
    """Factor maxima and sums along ``axis`` for each candidate tile size (others whole).

    All candidates are evaluated at once: their tiles are concatenated along ``axis``.
    """
    cuts = [[group.view[a]] for a in range(4)]
    cuts[0] = [1]
    cuts[axis] = list(sizes)
    ivs = [tile_intervals(group.view[axis], t) for t in sizes]
    starts = np.cumsum([0] + [len(lo) for lo, _ in ivs[:-1]])
    box = list(grid_box(group.view, tuple(c[0] for c in cuts)))
    box[axis] = (np.concatenate([lo for lo, _ in ivs]), np.concatenate([hi for _, hi in ivs]))
    terms = _terms_box(graph, group, (box[0], box[1], box[2], box[3]), cuts, ctx, parts)
    maxes, sums, scales = {}, {}, {}
    for name, got in terms.items():
        rows = [np.asarray(f[axis], dtype=np.float64) for _, f in got]
        maxes[name] = np.array([np.maximum.reduceat(r, starts) for r in rows]).reshape(
            len(rows), len(sizes)
        )
        sums[name] = np.array([np.add.reduceat(r, starts) for r in rows]).reshape(
            len(rows), len(sizes)
        )
        scales[name] = np.array([sc for sc, _ in got], dtype=np.float64)
    return AxisStats(sizes, maxes, sums, scales)


def combine(stats: list[AxisStats], name: str, use: str) -> np.ndarray:
    """Bound (use='max') or total (use='sum') of a resource over the candidate grid."""
    shape = tuple(len(s.sizes) for s in stats)
    scales = stats[0].scales[name]
    total = np.zeros(shape)
    for k, scale in enumerate(scales):
        term = np.full(shape, float(scale))
        for a, s in enumerate(stats):
            table = s.maxes[name] if use == "max" else s.sums[name]
            view = [1] * len(stats)
            view[a] = len(s.sizes)
            term = term * table[k].reshape(view)
        total = total + term
    return total


@dataclass(frozen=True, slots=True)
class Tiling:
    """The chosen tile sizes of a group and its grid of tiles."""

    group: str
    tile: tuple[int, int, int, int]
    grid: tuple[int, int, int, int]
    parts: int = 1

    @property
    def n_tiles(self) -> int:
        """Number of tiles (a tile of a split group has ``parts`` slices)."""
        return math.prod(self.grid)

    @property
    def n_slices(self) -> int:
        """Number of slices: tiles x input-channel parts."""
        return self.n_tiles * self.parts


def make_tiling(group: NeuronGroup, tile: tuple[int, int, int, int], parts: int = 1) -> Tiling:
    """The Tiling of ``group`` cut by ``tile`` (and into ``parts`` input-channel parts)."""
    grid = tuple(-(-s // t) for s, t in zip(group.view, tile, strict=True))
    return Tiling(group.name, tile, (grid[0], grid[1], grid[2], grid[3]), parts)


def slice_bounds(
    graph: Graph,
    group: NeuronGroup,
    tile: tuple[int, int, int, int],
    ctx: SplitContext,
    parts: int = 1,
) -> tuple[dict[str, float], dict[str, float]]:
    """Upper bounds on each resource of the largest soma slice and the largest other part.

    The soma part spikes to the group's consumers; a partial part sends one edge per neuron,
    to the soma's core (its memory and fan-in are at most the soma's, which holds the
    partial-sum synapses and the direct inputs besides its share). Equal when unsplit.
    """
    terms = _terms_of(graph, group, tile, ctx, parts)
    soma = {
        name: float(sum(s * math.prod(float(x.max(initial=0)) for x in f) for s, f in terms[name]))
        for name in RESOURCES
    }
    if parts == 1:
        return soma, soma
    return soma, dict(soma, fanout=soma["neurons"], dests=1.0)


def tile_bounds(
    graph: Graph,
    group: NeuronGroup,
    tile: tuple[int, int, int, int],
    ctx: SplitContext,
    parts: int = 1,
) -> dict[str, float]:
    """Upper bounds on each resource of the largest slice of one tiling (all parts)."""
    soma, partial = slice_bounds(graph, group, tile, ctx, parts)
    return {r: max(soma[r], partial[r]) for r in RESOURCES}


def fits(bounds: Mapping[str, float], limits: Limits) -> bool:
    """True when every bound is within its limit."""
    return all(bounds[r] <= limits.get(r) for r in RESOURCES)


def allowances(
    graph: Graph,
    found: list[NeuronGroup],
    host: tuple[str, ...],
    limits: Limits,
    profile: HardwareProfile,
) -> dict[str, float]:
    """Per on-core group: its neuron / memory core bound, shared among its consumers."""
    readers: dict[str, int] = {}
    for g in found:
        for src in {t.value for t in g.terms if t.kind == "core"}:
            readers[src] = readers.get(src, 0) + (g.name not in host)
    bits, sharing = bits_per_synapse(profile), profile.core.conv_weight_sharing
    out: dict[str, float] = {}
    for g in found:
        if g.name in host or not readers.get(g.name):
            continue
        out[g.name] = group_floor(graph, g, limits, bits, sharing) / readers[g.name]
    return out


def group_floor(
    graph: Graph, group: NeuronGroup, limits: Limits, bits: int, sharing: bool
) -> float:
    """Cores a group needs on any mapping: max(neurons, least synapse memory) over limits."""
    whole = (1, group.view[1], group.view[2], group.view[3])
    mem = group_resources(graph, group, whole, bits, sharing).syn_bits.total()
    return max(group.neurons / limits.neurons, mem / limits.syn_bits)
