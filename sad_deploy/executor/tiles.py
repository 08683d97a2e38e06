"""Vectorised per-core counting over a group's tile grid: element splits and spike routing.

Tile masks are separable: the elements of a value that tile ``(d0, d1, d2, d3)`` of a group
reads (or holds) are a product of one mask per axis, and the mask of axis a depends only on
d_a (every ``routing.MASK_MAPS`` entry maps axes independently). So per-axis tables with one
row per grid coordinate describe every tile, and counts over tiles become bincounts (element
splits) or one small matrix product per axis (spike routing), for all time steps at once.

* ``Splitter``: element -> tile index of one node (the old "last tile wins" assignment:
  per axis the largest coordinate whose mask holds the element, tile 0 where an axis has
  none), and per-(core, step) sums of per-element counts.
* ``Router``: for one source neuron node, K[t, (src tile, dst tile)] = spikes of source tile
  sent to destination tile, as s contracted with J_a[(A, d), i] = 1[src coord(i) = A] *
  M_a[d, i] axis by axis. A destination core that holds several reading tiles (shared cores,
  several core terms) must receive each spike once: those cores are counted element-wise
  from their union of reads instead ("explicit" entries). A group split by input channel
  reads as one slice set per part (``router_dests``): part k's cores, with its synapse ops
  passing only the channels part k holds, so a spike goes to the part of its channel.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from types import MappingProxyType

import numpy as np
import torch

from sad_deploy.counts import CountAccumulator
from sad_deploy.executor.routing import (
    NO_KEEP,
    Geometry,
    Keep,
    flat_product,
    tile_masks,
    unique_inverse,
    walk_masks,
)
from sad_deploy.ir import Graph
from sad_deploy.partition import NeuronGroup, SliceTable
from sad_deploy.partition.groups import Step
from sad_deploy.partition.intervals import view4

Route = tuple[tuple[Step, ...], Keep]
"""The path of one core term and the input channels its slices hold (``routing.Keep``)."""

Dests = list[tuple[SliceTable, list[Route]]]
"""Destination slice sets reading a source (one per part of a split group, ``cores`` being
that part's) and the route of each of their core terms on it."""


def _view(shape: tuple[int, ...]) -> tuple[int, int, int, int]:
    view = view4(shape)
    assert view is not None
    return view


def _flat(coords: list[np.ndarray], grid: tuple[int, ...]) -> np.ndarray:
    """Row-major flat tile index of broadcastable per-axis coordinates."""
    return ((coords[0] * grid[1] + coords[1]) * grid[2] + coords[2]) * grid[3] + coords[3]


def axis_masks(
    graph: Graph, table: SliceTable, path: tuple[Step, ...], keep: Keep = NO_KEEP
) -> list[np.ndarray]:
    """Per axis a: (grid[a], n_a) masks over the value at the end of ``path`` read by tile
    coordinate d on axis a (one walk per coordinate, all axes walked together)."""
    g, gshape = table.grid, graph.meta(table.group).shape
    rows: list[list[np.ndarray]] = [[] for _ in range(4)]
    for k in range(max(g)):
        coords = [np.array(min(k, n - 1)) for n in g]
        flat = int(_flat(coords, g))
        masks = walk_masks(graph, path, tile_masks(table, flat, gshape), keep)
        for a in range(4):
            if k < g[a]:
                rows[a].append(masks[a])
    return [np.stack(r) for r in rows]


def group_coords(table: SliceTable, shape: tuple[int, ...]) -> list[np.ndarray]:
    """Per-axis tile coordinate of every element of the group's own value."""
    view = _view(shape)
    out = []
    for a in range(4):
        i = np.arange(view[a])
        if a == 0:
            i = np.minimum(i, table.view[0] - 1)  # multiplexed batch: the same cores
        out.append(i // table.tile[a])
    return out


def _last(masks: np.ndarray) -> np.ndarray:
    """Largest row holding each column, -1 where none."""
    hit = masks.any(axis=0)
    last = masks.shape[0] - 1 - np.argmax(masks[::-1], axis=0)
    return np.where(hit, last, -1)


@dataclass(frozen=True, slots=True)
class _Unit:
    """One separable (destination group, core term) of a source: per-axis J and entries."""

    j: tuple[torch.Tensor, ...]
    keep: np.ndarray
    """Flat K entries kept (their destination core is not explicit)."""


class Router:
    """Packets, hops and crossings of one source neuron node's spikes, for all steps."""

    def __init__(self, graph: Graph, src: SliceTable, dests: Dests,
                 geo: Geometry) -> None:  # fmt: skip
        shape = graph.meta(src.group).shape
        self.view = _view(shape)
        coords = group_coords(src, shape)
        masks = [[axis_masks(graph, t, p, k) for p, k in paths] for t, paths in dests]
        explicit = _explicit_cores(dests, masks)
        self.units: list[_Unit] = []
        src_c: list[np.ndarray] = []
        dst_c: list[np.ndarray] = []
        for (table, _), m in zip(dests, masks, strict=True):
            for axes in m:
                unit, s_core, d_core = _unit(src, table, coords, axes, explicit)
                self.units.append(unit)
                src_c.append(s_core)
                dst_c.append(d_core)
        self.exp = _explicit_pairs(src, coords, dests, masks, explicit)
        if self.exp is not None:
            src_c.append(self.exp[2])
            dst_c.append(self.exp[3])
        s_all, d_all = np.concatenate(src_c), np.concatenate(dst_c)
        self.cores, local = unique_inverse(np.concatenate([s_all, d_all]))
        self.src_local, self.dst_local = local[: len(s_all)], local[len(s_all) :]
        costs = geo.costs(s_all, d_all)
        self.weights = {k: costs[k].astype(np.float64) for k in ("intra", "ew", "ns", "cross")}

    def _step_counts(self, fired: torch.Tensor) -> np.ndarray:
        """K (entries,): one step's spikes ``fired`` (...) per (source tile, destination core)."""
        s = fired.reshape(self.view).to(torch.float64)
        parts = []
        for unit in self.units:
            x = s
            for a in np.argsort([j.shape[0] / j.shape[1] for j in unit.j]).tolist():
                x = torch.movedim(torch.movedim(x, a, -1) @ unit.j[a].T, -1, a)
            parts.append(x.reshape(-1)[torch.from_numpy(unit.keep)].numpy())
        if self.exp is not None:
            elem, entry, _, _ = self.exp
            n_e = int(entry.max()) + 1 if len(entry) else 0
            flat = s.reshape(-1)[torch.from_numpy(elem)].numpy()
            parts.append(np.bincount(entry, weights=flat, minlength=n_e))
        return np.concatenate(parts) if parts else np.zeros(0)

    def add(self, acc: CountAccumulator, node: str, start: int, fired: torch.Tensor) -> None:
        """Add the routing cells of every step of ``fired`` (T, ...) spikes of ``node``.

        Step by step: an official-size layer has tens of millions of entries, and all steps'
        float64 products at once took GBs.
        """
        n = len(self.cores)
        names = {"intra": "intra_tile_packets", "ew": "hops_ew", "ns": "hops_ns",
                 "cross": "chip_crossings"}  # fmt: skip
        for t in range(fired.shape[0]):
            k = self._step_counts(fired[t])
            fields = {
                "packets": _core_sums(self.src_local, k, n),
                "packets_in": _core_sums(self.dst_local, k, n),
            }
            for key, name in names.items():
                fields[name] = _core_sums(self.src_local, k * self.weights[key], n)
            hit = (fields["packets"] > 0) | (fields["packets_in"] > 0)
            cores = self.cores[hit]
            at = np.full(len(cores), start + t, dtype=np.int64)
            acc.add_block(node, cores, at, **{f: v[hit] for f, v in fields.items()})


def _core_sums(local: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """(n,) int64 sums of per-entry ``values`` by the entries' local core index."""
    return np.rint(np.bincount(local, weights=values, minlength=n)).astype(np.int64)


def _explicit_cores(dests: Dests, masks: list[list[list[np.ndarray]]]) -> np.ndarray:
    """Destination cores holding more than one reading tile (sorted)."""
    held = [t.cores for (t, paths) in dests for _ in paths]
    if not held:
        return np.zeros(0, dtype=np.int64)
    cores, n = np.unique(np.concatenate(held), return_counts=True)
    return cores[n > 1]


def _unit(src: SliceTable, dst: SliceTable, coords: list[np.ndarray], axes: list[np.ndarray],
          explicit: np.ndarray) -> tuple[_Unit, np.ndarray, np.ndarray]:  # fmt: skip
    """J per axis and the (src core, dst core) of every kept entry."""
    js, a_idx, d_idx = [], [], []
    for a in range(4):
        onehot = coords[a][None, :] == np.arange(src.grid[a])[:, None]  # (gs, n)
        both = onehot[:, None, :] & axes[a][None, :, :]  # (gs, gd, n)
        pa, pd = np.nonzero(both.any(axis=2))
        js.append(torch.from_numpy(both[pa, pd].astype(np.float64)))
        a_idx.append(pa)
        d_idx.append(pd)
    grids = [np.ix_(*a_idx), np.ix_(*d_idx)]
    s_flat = _flat(list(grids[0]), src.grid).reshape(-1)
    d_flat = _flat(list(grids[1]), dst.grid).reshape(-1)
    d_core = dst.cores[d_flat]
    keep = np.flatnonzero(~np.isin(d_core, explicit))
    return _Unit(tuple(js), keep), src.cores[s_flat[keep]], d_core[keep]


def _union(reads: list[np.ndarray]) -> np.ndarray:
    """Sorted union of sorted, duplicate-free flat index sets."""
    return reads[0] if len(reads) == 1 else unique_inverse(np.concatenate(reads))[0]


def _explicit_reads(dests: Dests, masks: list[list[list[np.ndarray]]],
                    explicit: np.ndarray) -> dict[int, list[np.ndarray]]:  # fmt: skip
    """Explicit core -> the flat element sets its reading tiles and core terms read."""
    reads: dict[int, list[np.ndarray]] = {}
    for (table, _), per_term in zip(dests, masks, strict=True):
        for flat in np.flatnonzero(np.isin(table.cores, explicit)).tolist():
            box = np.unravel_index(flat, table.grid)
            held = reads.setdefault(int(table.cores[flat]), [])
            held += [flat_product([axes[a][int(box[a])] for a in range(4)]) for axes in per_term]
    return reads


def _explicit_pairs(
    src: SliceTable, coords: list[np.ndarray], dests: Dests,
    masks: list[list[list[np.ndarray]]], explicit: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:  # fmt: skip
    """(element, entry) pairs of the explicit cores and each entry's (src core, dst core).

    One packet per (element, core): each core's reads are united, then its entries are the
    source tiles of those elements, in (core, source tile) order. Linear in the elements read
    (official SAD's large layers read tens of millions per core; a global sort took minutes).
    """
    if not len(explicit):
        return None
    src_tile = _flat([c.reshape([-1 if b == a else 1 for b in range(4)])
                      for a, c in enumerate(coords)], src.grid).reshape(-1)  # fmt: skip
    elems, entries, s_cores, d_cores = [], [], [], []
    n_entries = 0
    for core, reads in sorted(_explicit_reads(dests, masks, explicit).items()):
        elem = _union(reads)
        tiles, entry = unique_inverse(src_tile[elem])
        elems.append(elem)
        entries.append(n_entries + entry)
        s_cores.append(src.cores[tiles])
        d_cores.append(np.full(len(tiles), core, dtype=np.int64))
        n_entries += len(tiles)
    if not elems:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, empty, empty
    return tuple(np.concatenate(x) for x in (elems, entries, s_cores, d_cores))  # type: ignore[return-value]


def part_table(table: SliceTable, part: int) -> SliceTable:
    """The slices of one input-channel part of a split group: its tiles on that part's cores."""
    if part == 0:
        return table
    return replace(table, cores=table.part_cores[:, part - 1].copy(), parts=1,
                   part_cores=np.zeros((0, 0), dtype=np.int64), splits=())  # fmt: skip


def part_routes(table: SliceTable, paths: list[tuple[Step, ...]]) -> list[list[Route]]:
    """Per part, the routes of ``paths`` its slices read (``partition.reads``' rule): part k
    holds channels [b_k, b_k+1) of every split op; a path through no split op (a direct
    input, an op left whole) reaches the soma part only."""
    if table.parts == 1:
        return [[(p, NO_KEEP) for p in paths]]
    out: list[list[Route]] = []
    for k in range(table.parts):
        keep = MappingProxyType({op: (b[k], b[k + 1]) for op, b in table.splits})
        out.append([(p, keep) for p in paths if k == 0 or any(s.node in keep for s in p)])
    return out


def router_dests(
    groups: Mapping[str, NeuronGroup], tables: Mapping[str, SliceTable], src: str
) -> Dests:
    """Destination slice sets reading ``src`` (every part of a split group) and the routes of
    their core terms on it."""
    out: Dests = []
    for g in groups.values():
        if g.name not in tables:
            continue
        paths = [t.path for t in g.terms if t.kind == "core" and t.value == src]
        if not paths:
            continue
        table = tables[g.name]
        for k, routes in enumerate(part_routes(table, paths)):
            if routes:
                out.append((part_table(table, k), routes))
    return out
