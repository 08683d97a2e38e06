"""Spike traffic between slices: the (lambda-1) hypergraph, its coarse version, and its costs.

One packet travels per spike and destination core (fan-out inside the core is free), so the
cost is a hypergraph connectivity cut: one hyperedge per source neuron, pinned to the cores
that hold its consumers, weighted by its firing rate. At slice granularity a hyperedge's pins
are counted as (neuron, destination slice) *pairs*: for destination slice d and source slice s
the pairs are |hull_d(source) ∩ s|, separable per axis, so they are enumerated axis by axis
(the product of the per-axis overlaps) and never per neuron.

Large terms are estimated from a uniform stride sample of destination tiles along H and W
(weights scaled by the inverse sampling fraction); ``PairTerm.exact`` says which.

Overlaps come from the exact per-axis read masks (``reads``), so a dilated conv charges a
source neuron only to the slices whose kernel taps land on it. A group split by input
channels has ``parts`` slices per tile (slice ``tile * parts + part``, part 0 the soma):
spikes go to the part that holds their channels, and every other part sends its partial
sums to the soma part, one graded packet per neuron and step (rate 1: a partial sum is
sent every step, since with thousands of inputs it is almost never zero).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass

import numpy as np

from sad_deploy.ir import Graph
from sad_deploy.partition.groups import NeuronGroup
from sad_deploy.partition.reads import Split, overlap_counts, source_masks
from sad_deploy.partition.resources import grid_box, lengths
from sad_deploy.partition.split import Tiling

MAX_PAIRS_PER_TERM = 1_500_000


@dataclass(frozen=True, slots=True)
class PairTerm:
    """Slice pairs of one (destination group, source group) hull."""

    dst: str
    src: str
    rate: float
    dst_grid: tuple[int, int, int, int]
    src_grid: tuple[int, int, int, int]
    overlaps: tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...]
    scale: float
    dst_parts: int = 1
    dst_part: int = 0
    src_parts: int = 1
    src_part: int = 0
    partial: bool = False

    @property
    def exact(self) -> bool:
        """True when every pair is enumerated (no sampling)."""
        return self.scale == 1.0

    def total(self) -> float:
        """Exact rate-weighted pair count (separable, no sampling)."""
        return self.rate * self.full_pairs

    @property
    def full_pairs(self) -> float:
        """Exact (neuron, destination slice) pair count."""
        return float(self._full)

    _full: float = 0.0


def axis_overlaps(
    mask: np.ndarray, size: int, tile: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(dst tile, src tile, source positions read) for every reading pair along one axis."""
    counts = overlap_counts(mask, size, tile)
    i, j = np.nonzero(counts > 0)
    return i.astype(np.int64), j.astype(np.int64), counts[i, j].astype(np.float64)


def _sample(
    overlaps: list[tuple[np.ndarray, np.ndarray, np.ndarray]], dst_grid: tuple[int, ...]
) -> tuple[list[tuple[np.ndarray, np.ndarray, np.ndarray]], float]:
    count = math.prod(len(o[0]) for o in overlaps)
    if count <= MAX_PAIRS_PER_TERM:
        return overlaps, 1.0
    stride = math.ceil(math.sqrt(count / MAX_PAIRS_PER_TERM))
    scale = 1.0
    out = list(overlaps)
    for axis in (2, 3):
        i, j, ln = out[axis]
        keep = i % stride == 0
        kept_tiles = len(range(0, dst_grid[axis], stride))
        scale *= dst_grid[axis] / max(kept_tiles, 1)
        out[axis] = (i[keep], j[keep], ln[keep])
    return out, scale


def pair_terms(
    graph: Graph,
    groups: Mapping[str, NeuronGroup],
    tilings: Mapping[str, Tiling],
    rates: Mapping[str, float],
    default_rate: float,
) -> list[PairTerm]:
    """Every (destination slice set, on-core source group) term, plus partial-sum terms."""
    terms: list[PairTerm] = []
    for name, tiling in tilings.items():
        group = groups[name]
        for part in range(tiling.parts):
            masks = source_masks(graph, group, tiling.tile, Split(tiling.parts, part))
            for (kind, src), m in masks.items():
                if kind != "core" or src not in tilings:
                    continue
                src_t = tilings[src]
                view = groups[src].view
                ov = [axis_overlaps(m[a], view[a], src_t.tile[a]) for a in range(4)]
                full = _full_pairs(ov)
                sampled, scale = _sample(ov, tiling.grid)
                terms.append(
                    PairTerm(
                        dst=name,
                        src=src,
                        rate=rates.get(src, default_rate),
                        dst_grid=tiling.grid,
                        src_grid=src_t.grid,
                        overlaps=tuple(sampled),
                        scale=scale,
                        dst_parts=tiling.parts,
                        dst_part=part,
                        src_parts=src_t.parts,
                        _full=full,
                    )
                )
            if part > 0:
                terms.append(_partial_term(group, tiling, part))
    return terms


def _partial_term(group: NeuronGroup, tiling: Tiling, part: int) -> PairTerm:
    """Part ``part`` of every tile sends its partial sums to the tile's soma part."""
    box = grid_box(group.view, tiling.tile)
    ov = []
    for a in range(4):
        idx = np.arange(tiling.grid[a], dtype=np.int64)
        ov.append((idx, idx, lengths(box[a]).astype(np.float64)))
    full = _full_pairs(ov)
    sampled, scale = _sample(ov, tiling.grid)
    return PairTerm(
        dst=group.name,
        src=group.name,
        rate=1.0,
        dst_grid=tiling.grid,
        src_grid=tiling.grid,
        overlaps=tuple(sampled),
        scale=scale,
        dst_parts=tiling.parts,
        src_parts=tiling.parts,
        src_part=part,
        partial=True,
        _full=full,
    )


def _full_pairs(ov: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> float:
    return float(math.prod(float(o[2].sum()) for o in ov))


def _flat(idx: list[np.ndarray], grid: tuple[int, ...]) -> np.ndarray:
    return ((idx[0] * grid[1] + idx[1]) * grid[2] + idx[2]) * grid[3] + idx[3]


def expand(term: PairTerm) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(dst flat tile, src flat tile, rate-weighted pairs x sampling scale) of a term."""
    grids = np.meshgrid(*[np.arange(len(o[0])) for o in term.overlaps], indexing="ij")
    sel = [g.ravel() for g in grids]
    di = [term.overlaps[a][0][sel[a]] for a in range(4)]
    si = [term.overlaps[a][1][sel[a]] for a in range(4)]
    w = np.ones(len(sel[0]))
    for a in range(4):
        w = w * term.overlaps[a][2][sel[a]]
    return _flat(di, term.dst_grid), _flat(si, term.src_grid), w * term.rate * term.scale


def core_edges(
    terms: list[PairTerm], cores: Mapping[str, np.ndarray]
) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, PairTerm]]:
    """(src core, dst core, weight, term) arrays per term, given each group's tile -> core."""
    for term in terms:
        d, s, w = expand(term)
        src = cores[term.src][s * term.src_parts + term.src_part]
        yield src, cores[term.dst][d * term.dst_parts + term.dst_part], w, term


@dataclass(frozen=True, slots=True)
class Costs:
    """Rate-weighted traffic costs of a core assignment."""

    pairs: float
    intra: float
    hops: float
    chip_crossings: float
    exact: bool
    partial: float = 0.0

    @property
    def packets(self) -> float:
        """Packets between distinct cores."""
        return self.pairs - self.intra


def traffic_costs(
    terms: list[PairTerm],
    cores: Mapping[str, np.ndarray],
    xyz: np.ndarray,
    chip_of: np.ndarray,
) -> Costs:
    """Packets, intra-core pairs, spike x hops and chip crossings (xyz: global core coords)."""
    pairs = sum(t.total() for t in terms)
    intra = hops = cross = partial = 0.0
    exact = True
    for s, d, w, term in core_edges(terms, cores):
        exact &= term.exact
        same = s == d
        intra += float(w[same].sum())
        if term.partial:
            partial += float(w[~same].sum())
        dist = np.abs(xyz[s] - xyz[d]).sum(axis=1)
        hops += float((w * dist).sum())
        cross += float(w[chip_of[s] != chip_of[d]].sum())
    if not exact:
        # Sampled terms estimate intra-core pairs too; keep the estimate within the exact total.
        intra = min(intra, pairs)
    return Costs(pairs, intra, hops, cross, exact, partial)
