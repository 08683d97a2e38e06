"""An independent checker of a Placement: recomputes every core's resources from the graph.

It trusts only the placement's claims (which nodes fold into which group, which tile sits on
which core) and re-derives the rest element by element, with its own index maps (no
intervals, no bounds): for each slice it enumerates the neurons, walks the folded nodes back
to the values outside the group, enumerates every connection of every synapse op, and unions
the source elements per core. It then checks, per core: neurons, synapse memory (with or
without conv weight sharing), fan-in axons (distinct source elements), fan-out edges
(distinct (neuron, destination core) pairs) and destination cores; per group: every neuron
on exactly one core; host-fed groups off the cores when the chip has no graded spikes.

Input-channel splits (``SliceTable.parts`` > 1): part k of a tile holds, of each synapse op in
``splits``, only the connections whose input channel offset inside its channel group lies in
the part's range (ops not in ``splits`` stay whole on part 0, as do direct inputs); it holds
one accumulator per neuron of the tile and sends each to the soma core (one fan-out edge per
neuron). The soma core adds one input axon and one synapse per neuron and other part. The
checker verifies that the ranges tile every op's channels, that the chip has graded spikes
to carry the partial sums, and that they are wide enough for each part's worst partial sum
(``_partial_widths``).

Meant for test-sized graphs (it enumerates every synapse); ``max_slices`` samples.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from sad_deploy.hwprofile import HardwareProfile
from sad_deploy.ir import (
    LIF,
    Conv2d,
    Graph,
    Heaviside,
    Linear,
)
from sad_deploy.partition.check_walk import Idx, SliceWalk
from sad_deploy.partition.placement import Placement, SliceTable

_SliceWalk = SliceWalk  # the name the executor's routing tests import


@dataclass
class CoreUse:
    """What one core holds, recomputed."""

    neurons: int = 0
    syn_bits: int = 0
    sources: dict[str, list[np.ndarray]] = field(default_factory=lambda: defaultdict(list))


@dataclass(frozen=True)
class CheckReport:
    """The checker's verdict: violations (empty when valid) and per-core usage."""

    violations: tuple[str, ...]
    usage: dict[int, dict[str, int]]

    @property
    def ok(self) -> bool:
        """True when nothing is violated."""
        return not self.violations


def _tile_elements(table: SliceTable, flat: int, shape: tuple[int, ...]) -> Idx:
    box = table.tile_box(flat)
    grids = np.meshgrid(*(np.arange(lo, hi) for lo, hi in box), indexing="ij")
    idx4 = np.stack([g.ravel() for g in grids], axis=1)
    if len(shape) == 2:
        return idx4[:, :2]
    return idx4


def _bits(profile: HardwareProfile) -> int:
    cap = profile.capacity(0)
    if cap.bits_per_synapse is not None:
        return cap.bits_per_synapse
    wb = profile.numerics.weight_bits
    return int(wb.v) if wb is not None else 8


def _core_of(table: SliceTable, idx: Idx) -> np.ndarray:
    """Core of each element (multi-indices over the group's per-step shape)."""
    view = np.array(table.view)
    full = np.zeros((len(idx), 4), dtype=np.int64)
    full[:, : idx.shape[1]] = idx
    full[:, 0] = np.minimum(full[:, 0], view[0] - 1)  # multiplexed batch: image 0's cores
    tiles = full // np.array(table.tile)
    g = table.grid
    flat = ((tiles[:, 0] * g[1] + tiles[:, 1]) * g[2] + tiles[:, 2]) * g[3] + tiles[:, 3]
    return table.cores[flat]


def _coverage(table: SliceTable) -> list[str]:
    count = np.zeros(table.view, dtype=np.int32)
    n_tiles = int(np.prod(table.grid))
    if len(table.cores) != n_tiles:
        return [f"{table.group}: {len(table.cores)} cores listed for {n_tiles} tiles"]
    for flat in range(n_tiles):
        box = table.tile_box(flat)
        count[tuple(slice(lo, hi) for lo, hi in box)] += 1
    if not (count == 1).all():
        return [
            f"{table.group}: {(count == 0).sum()} neurons on no core, "
            f"{(count > 1).sum()} on several"
        ]
    return []


def _neuron_nodes(graph: Graph) -> list[str]:
    return [n.name for n in graph.nodes if isinstance(n.op, LIF | Heaviside)]


@dataclass
class _Tally:
    """What the checker accumulates over slices."""

    use: dict[int, CoreUse] = field(default_factory=lambda: defaultdict(CoreUse))
    edges: list[np.ndarray] = field(default_factory=list)  # (src core, src id, element, dst)
    bad: list[str] = field(default_factory=list)
    src_id: dict[str, int] = field(default_factory=dict)

    def sid(self, name: str) -> int:
        """A distinct id per source (neuron groups and partial-sum parts alike)."""
        return self.src_id.setdefault(name, len(self.src_id))


def _split_ranges(graph: Graph, t: SliceTable, bad: list[str]) -> list[dict[str, tuple[int, int]]]:
    """Per part, op -> channel offsets it holds; violations if the ranges do not tile."""
    ranges: list[dict[str, tuple[int, int]]] = [{} for _ in range(t.parts)]
    for op, b in t.splits:
        node = graph.get(op)
        if node is None or not isinstance(node.op, Conv2d | Linear):
            bad.append(f"{t.group}: split op {op} is not a synapse op of the graph")
            continue
        chans = int(graph.params[node.op.weight].shape[1])
        steps = np.diff(np.asarray(b))
        if len(b) != t.parts + 1 or b[0] != 0 or b[-1] != chans or (steps <= 0).any():
            bad.append(f"{t.group}: split of {op} {list(b)} does not tile its {chans} channels")
            continue
        for k in range(t.parts):
            ranges[k][op] = (int(b[k]), int(b[k + 1]))
    if t.parts > 1 and t.part_cores.shape != (len(t.cores), t.parts - 1):
        bad.append(f"{t.group}: part cores {t.part_cores.shape} for {len(t.cores)} tiles")
    return ranges


def _partial_widths(
    graph: Graph, t: SliceTable, ranges: list[dict[str, tuple[int, int]]], profile: HardwareProfile
) -> list[str]:
    """Parts 1.. whose worst partial sum does not fit the signed graded payload.

    A part's sum, in weight-mantissa units, is at most sum over its ops of channels * kernel
    taps * max|w| * max|x| (x: 1 for spikes, 2^g - 1 for a g-bit graded input); it needs
    bit_length + 1 bits.
    """
    num = profile.numerics
    if num.format != "fixed" or num.weight_bits is None or profile.is_unconstrained:
        return []
    wb, gb = int(num.weight_bits.v), int(num.graded_spike_bits.v)
    w_max = (1 << (wb - 1)) - 1 if num.weight_signed else (1 << wb) - 1
    out = []
    for k in range(1, t.parts):
        bound = 0
        for op, (lo, hi) in ranges[k].items():
            node = graph.node(op)
            w = graph.params[node.op.weight].shape  # type: ignore[attr-defined]
            taps = int(np.prod(w[2:])) if isinstance(node.op, Conv2d) else 1
            x_max = 1 if graph.meta(node.inputs[0]).kind == "spike" else (1 << gb) - 1
            bound += (hi - lo) * taps * w_max * x_max
        need = bound.bit_length() + 1
        if need > gb:
            out.append(f"{t.group}: part {k}'s partial sums need {need} bits > {gb} graded")
    return out


def _check_slice(
    graph: Graph,
    placement: Placement,
    t: SliceTable,
    flat: int,
    ctx: tuple[int, bool, bool],
    tables: dict[str, SliceTable],
    ranges: list[dict[str, tuple[int, int]]],
    tally: _Tally,
) -> None:
    """Walk every part of tile ``flat`` and charge its core."""
    bits, share, graded = ctx
    node = graph.node(t.group)
    idx = _tile_elements(t, flat, node.meta.shape)
    soma = int(t.cores[flat])
    elements = np.ravel_multi_index(tuple(idx.T), node.meta.shape) if len(idx) else idx[:, 0]
    for part in range(t.parts):
        core = soma if part == 0 else int(t.part_cores[flat, part - 1])
        walk = SliceWalk(graph, placement, t.group, bits, share, (part, ranges[part]))
        walk.value(node.inputs[0], idx, False)
        u = tally.use[core]
        u.neurons += len(idx)  # the soma's neurons, or one accumulator per neuron
        u.syn_bits += walk.syn_bits
        if part > 0:  # partial sums: one graded input axon and synapse per neuron at the soma
            key = f"{t.group}#part{part}"
            tally.use[soma].sources[key].append(np.asarray(elements, dtype=np.int64))
            tally.use[soma].syn_bits += len(idx) * bits
            if core != soma:
                n = len(elements)
                rows = [np.full(n, core), np.full(n, tally.sid(key)), elements, np.full(n, soma)]
                tally.edges.append(np.stack(rows, axis=1).astype(np.int64))
        for src, got in walk.sources.items():
            arr = np.unique(np.concatenate(got))
            u.sources[src].append(arr)
            if src in tables:
                multi = np.stack(np.unravel_index(arr, graph.meta(src).shape), axis=1)
                cores = _core_of(tables[src], multi)
                rows = [cores, np.full_like(arr, tally.sid(src)), arr, np.full_like(arr, core)]
                tally.edges.append(np.stack(rows, axis=1))
            elif not graded and graph.meta(src).kind != "spike":
                tally.bad.append(
                    f"{t.group} tile {flat}: reads real host value {src} on a chip "
                    "without graded spikes"
                )


def check_placement(
    graph: Graph, placement: Placement, profile: HardwareProfile, max_slices: int | None = None
) -> CheckReport:
    """Recompute every core's resources from ``graph`` and list every violated limit."""
    tally = _Tally()
    bad = tally.bad
    tables = {t.group: t for t in placement.slices}
    host = set(placement.host_groups)
    for name in _neuron_nodes(graph):
        if (name in tables) == (name in host):
            bad.append(f"neuron group {name}: placed {name in tables}, on host {name in host}")
    for t in tables.values():
        bad.extend(_coverage(t))
    graded = profile.accepts_graded_input
    ctx = (_bits(profile), profile.core.conv_weight_sharing, graded)
    sampled = False
    for t in tables.values():
        ranges = _split_ranges(graph, t, bad)
        if t.parts > 1 and not graded and not profile.is_unconstrained:
            bad.append(f"{t.group}: split into {t.parts} parts on a chip without graded spikes")
        elif t.parts > 1:
            bad.extend(_partial_widths(graph, t, ranges, profile))
        flats = range(len(t.cores))
        if max_slices is not None and len(t.cores) > max_slices:
            flats = range(0, len(t.cores), -(-len(t.cores) // max_slices))
            sampled = True
        for flat in flats:
            _check_slice(graph, placement, t, flat, ctx, tables, ranges, tally)
    return _limits(placement, profile, tally.use, tally.edges, sampled, bad)


def _out_edges(edges: list[np.ndarray]) -> tuple[dict[int, int], dict[int, int]]:
    """Per source core: distinct (neuron, destination core) pairs and destination cores."""
    if not edges:
        return {}, {}
    rows = np.unique(np.concatenate(edges), axis=0)
    cores, fanout = np.unique(rows[:, 0], return_counts=True)
    dest_rows = np.unique(rows[:, [0, 3]], axis=0)
    d_cores, dests = np.unique(dest_rows[:, 0], return_counts=True)
    return dict(zip(cores.tolist(), fanout.tolist(), strict=True)), dict(
        zip(d_cores.tolist(), dests.tolist(), strict=True)
    )


def _limits(
    placement: Placement,
    profile: HardwareProfile,
    use: dict[int, CoreUse],
    edges: list[np.ndarray],
    sampled: bool,
    bad: list[str],
) -> CheckReport:
    local = dict(
        zip(placement.positions.core.tolist(), placement.positions.local.tolist(), strict=True)
    )
    fanout, dests = _out_edges(edges)
    usage: dict[int, dict[str, int]] = {}
    for core in sorted(set(use) | set(fanout)):
        u = use.get(core, CoreUse())
        row = {
            "neurons": u.neurons,
            "syn_bits": u.syn_bits,
            "fanin": sum(len(np.unique(np.concatenate(v))) for v in u.sources.values()),
            "fanout": fanout.get(core, 0),
            "dests": dests.get(core, 0),
        }
        usage[core] = row
        if profile.is_unconstrained:
            continue
        if core not in local:
            bad.append(f"core {core} holds slices but has no position")
            continue
        cap = profile.capacity(local[core] if profile.core.per_core else 0)
        limits = {
            "neurons": cap.neurons,
            "syn_bits": cap.synapse_mem_bits,
            "fanin": cap.fanin_axons,
            "fanout": None if sampled else cap.fanout_edges,
            "dests": None if sampled else cap.dest_cores,
        }
        for key, lim in limits.items():
            if lim is not None and row[key] > lim:
                bad.append(f"core {core}: {key} {row[key]} > {lim}")
    return CheckReport(tuple(bad), usage)
