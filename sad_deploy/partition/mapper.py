"""``partition``: neuron groups -> slices -> cores -> chips -> mesh positions, plus traffic."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from sad_deploy.errors import PartitionError
from sad_deploy.hwprofile import HardwareProfile
from sad_deploy.ir import Graph
from sad_deploy.partition import errors as perr
from sad_deploy.partition.bound import lower_bound
from sad_deploy.partition.choose import choose_tile, fewest_parts, psum_bits
from sad_deploy.partition.groups import NeuronGroup, find_groups
from sad_deploy.partition.hypergraph import PairTerm, pair_terms, traffic_costs
from sad_deploy.partition.mesh import MeshMapping, chip_count, chips_needed, map_to_mesh
from sad_deploy.partition.pack import packed_cores
from sad_deploy.partition.place import SliceInfo, sequential_cores
from sad_deploy.partition.placement import Placement, SliceTable, Traffic
from sad_deploy.partition.reads import (
    consumer_masks,
    max_parts,
    part_bounds,
    split_ops,
    synapse_channels,
)
from sad_deploy.partition.resources import bits_per_synapse, group_resources
from sad_deploy.partition.split import (
    RESOURCES,
    Consumer,
    SplitContext,
    Tiling,
    allowances,
    core_limits,
    make_tiling,
    slice_bounds,
    tile_bounds,
)
from sad_deploy.partition.width import partial_sum_format, too_wide
from sad_deploy.passes.group_neurons import GLUE

DEFAULT_RATE = 0.1
STRATEGIES = ("optimized", "sequential")


@dataclass(frozen=True, slots=True)
class Plan:
    """Groups split into host and core ones, with the chosen tilings."""

    groups: dict[str, NeuronGroup]
    host_groups: tuple[str, ...]
    tilings: dict[str, Tiling]
    bounds: dict[str, dict[str, float]]
    ctx: SplitContext
    coarse: frozenset[str] = frozenset()
    #: per group, (soma slice, other part) bounds (``split.slice_bounds``)
    slots: dict[str, tuple[dict[str, float], dict[str, float]]] = field(default_factory=dict)


def _host_groups(
    graph: Graph, groups: list[NeuronGroup], profile: HardwareProfile
) -> tuple[str, ...]:
    """Groups fed a real host value on a chip that cannot receive graded input.

    Binary spikes from the host (spike graph inputs, host-side spike ops, host groups) are
    ordinary spike packets and need no graded input.
    """
    if profile.accepts_graded_input or profile.is_unconstrained:
        return ()
    return tuple(
        g.name for g in groups if any(graph.meta(t.value).kind != "spike" for t in g.host_terms())
    )


class _CoarserConsumers(Exception):
    """Sequential fill tiled a group's consumers so finely that its fan-out cannot fit."""

    def __init__(self, group: str, error: PartitionError) -> None:
        super().__init__(group)
        self.group = group
        self.error = error


def _found(graph: Graph, multiplex_batch: bool) -> list[NeuronGroup]:
    """The graph's neuron groups; multiplexed, each holds one image of the batch."""
    found = list(find_groups(graph).groups)
    return [replace(g, view=(1, *g.view[1:])) for g in found] if multiplex_batch else found


def plan_tilings(
    graph: Graph,
    profile: HardwareProfile,
    strategy: str,
    rates: Mapping[str, float],
    default_rate: float,
    multiplex_batch: bool,
) -> Plan:
    """Find the groups, put host-fed ones on the host, tile the rest (reverse topological).

    Sequential fill cuts consumers into the smallest slices; where that leaves a producer's
    neuron more destination slices than its fan-out allows, those consumers are tiled as
    the optimized strategy would (coarser) and the plan is redone, so the baseline maps
    wherever the optimized strategy does.
    """
    found = _found(graph, multiplex_batch)
    coarse: set[str] = set()
    while True:
        try:
            return _plan(graph, profile, found, strategy, rates, default_rate, frozenset(coarse))
        except _CoarserConsumers as short:
            readers = {
                g.name
                for g in found
                if any(t.kind == "core" and t.value == short.group for t in g.terms)
            }
            if readers <= coarse:  # already coarse: report the fan-out shortage itself
                raise short.error from None
            coarse |= readers


def _split_context(
    graph: Graph,
    found: list[NeuronGroup],
    host: tuple[str, ...],
    profile: HardwareProfile,
    rates: Mapping[str, float],
    default_rate: float,
    consumers: dict[str, list[Consumer]],
) -> SplitContext:
    limits = core_limits(profile)
    return SplitContext(
        limits=limits,
        bits=bits_per_synapse(profile),
        sharing=profile.core.conv_weight_sharing,
        rates=rates,
        default_rate=default_rate,
        consumers=consumers,
        graded=profile.accepts_graded_input and not profile.is_unconstrained,
        allowance=allowances(graph, found, host, limits, profile),
        psum=partial_sum_format(profile),
    )


def check_fits(
    graph: Graph, profile: HardwareProfile, *, chips: int | None = None,
    multiplex_batch: bool = False,
) -> int:  # fmt: skip
    """The core lower bound (``bound``), refused at once when the system cannot hold it.

    The bound does not depend on firing rates, so a model far too large for a chip fails
    here in a second, before the calibration run that ``partition`` needs (minutes at the
    official size).

    Raises:
        PartitionError: even the lower bound needs more chips than the system has.
    """
    found = _found(graph, multiplex_batch)
    host = _host_groups(graph, found, profile)
    ctx = _split_context(graph, found, host, profile, {}, DEFAULT_RATE, {})
    on_core = [g.name for g in found if g.name not in host]
    need = lower_bound(graph, {g.name: g for g in found}, on_core, ctx)
    chips_needed(profile, need, chips, multiplex_batch, bound=True)
    return need


def _plan(
    graph: Graph,
    profile: HardwareProfile,
    found: list[NeuronGroup],
    strategy: str,
    rates: Mapping[str, float],
    default_rate: float,
    coarse: frozenset[str],
) -> Plan:
    host = _host_groups(graph, found, profile)
    groups = {g.name: g for g in found}
    consumers: dict[str, list[Consumer]] = {}
    ctx = _split_context(graph, found, host, profile, rates, default_rate, consumers)
    tilings: dict[str, Tiling] = {}
    bounds: dict[str, dict[str, float]] = {}
    slots: dict[str, tuple[dict[str, float], dict[str, float]]] = {}
    for group in reversed(found):
        if group.name in host:
            continue
        how = "optimized" if group.name in coarse else strategy
        choice = choose_tile(graph, group, ctx, how)
        if choice is None:
            raise _no_fit(graph, group, ctx, profile, how)
        tile, parts = choice
        tilings[group.name] = make_tiling(group, tile, parts)
        soma, partial = slice_bounds(graph, group, tile, ctx, parts)
        slots[group.name] = (soma, partial)
        bounds[group.name] = {r: max(soma[r], partial[r]) for r in RESOURCES}
        for src, m in consumer_masks(graph, group, tile, parts).items():
            if src not in host:
                consumers.setdefault(src, []).append(Consumer(m))
    ordered = {g.name: tilings[g.name] for g in found if g.name in tilings}
    return Plan(groups, host, ordered, bounds, ctx, coarse, slots)


def _no_fit(
    graph: Graph,
    group: NeuronGroup,
    ctx: SplitContext,
    profile: HardwareProfile,
    strategy: str,
) -> Exception:
    """A PartitionError, or (sequential fill, fan-out short) a request for coarser consumers.

    A group that a split would fit but whose partial sums no split keeps within the graded
    spikes gets the width error (bits needed with the most parts, bits available).
    """
    resource_only = fewest_parts(graph, group, ctx, check_width=False)
    if resource_only is not None and fewest_parts(graph, group, ctx) is None:
        top = max_parts(graph, group)
        synapses = [t.value for t in group.terms if t.kind == "synapse"]
        bits = psum_bits(graph, group, ctx, top)
        return too_wide(synapses[0], group.where(), bits, top, ctx.psum, profile.name)
    one = tile_bounds(graph, group, (1, 1, 1, 1), ctx)
    lims = {r: ctx.limits.get(r) for r in RESOURCES}
    over = {r for r in RESOURCES if one[r] > lims[r]}
    synapses = [t.value for t in group.terms if t.kind == "synapse"]
    error = perr.no_fit(group, synapses, one, lims, profile.name, ctx.graded)
    if strategy == "sequential" and over and over <= {"fanout", "dests"}:
        return _CoarserConsumers(group.name, error)
    return error


def _slice_table(graph: Graph, plan: Plan, name: str, cores: np.ndarray) -> SliceTable:
    """The slice table of one group; a split group's parts 1.. go to ``part_cores``."""
    t = plan.tilings[name]
    by_tile = cores.astype(np.int64).reshape(t.n_tiles, t.parts)
    if t.parts == 1:
        return SliceTable(name, plan.groups[name].view, t.tile, t.grid, by_tile[:, 0].copy())
    splits = tuple(
        (op, part_bounds(synapse_channels(graph, op), t.parts))
        for op in split_ops(plan.groups[name])
    )
    return SliceTable(
        name,
        plan.groups[name].view,
        t.tile,
        t.grid,
        by_tile[:, 0].copy(),
        t.parts,
        by_tile[:, 1:].copy(),
        splits,
    )


def _notes(plan: Plan, default_rate: float, multiplex_batch: bool) -> list[str]:
    notes = [f"rates: {default_rate} spikes/neuron/step where a group has no calibrated rate"]
    notes += [
        f"input-channel split: {name} in {t.parts} parts per tile, partial sums to the soma "
        "core as graded spikes"
        for name, t in plan.tilings.items()
        if t.parts > 1
    ]
    if plan.coarse:
        notes.append(
            f"{len(plan.coarse)} groups tiled as optimized: sequential fill left their "
            "producers more destination slices than fan-out edges"
        )
    if multiplex_batch:
        notes.append("batch axis time-multiplexed: latency of multi-image stages x batch size")
    return notes


def _node_groups(graph: Graph, plan: Plan) -> tuple[dict[str, str], tuple[str, ...]]:
    node_group: dict[str, str] = {}
    for name in plan.tilings:
        node_group[name] = name
        for owned in plan.groups[name].owned:
            node_group[owned] = name
    host: list[str] = []
    for node in graph.nodes:
        if node.name in node_group:
            continue
        if node.meta.kind == "spike" and isinstance(node.op, GLUE):
            node_group[node.name] = "<routing>"
        else:
            host.append(node.name)
    return node_group, tuple(host)


def _host_traffic(
    graph: Graph, plan: Plan, rates: Mapping[str, float], dflt: float
) -> tuple[float, float]:
    """(spikes per step cores -> host, values per step host -> cores)."""
    node_group, _ = _node_groups(graph, plan)
    to_host = 0.0
    for name in plan.tilings:
        readers = graph.consumers(name)
        if any(node_group.get(r.name) is None for r in readers) or graph.output_keys(name):
            to_host += rates.get(name, dflt) * plan.groups[name].neurons
    to_core = 0.0
    for name, tiling in plan.tilings.items():
        res = group_resources(graph, plan.groups[name], tiling.tile, plan.ctx.bits, False)
        for (kind, src), hb in res.hulls.items():
            if kind == "host" or src in plan.host_groups:
                w = rates.get(src, dflt) if kind == "core" else 1.0
                vol = np.prod([float(np.maximum(iv[1] - iv[0], 0).sum()) for iv in hb])
                to_core += w * float(vol)
    return to_host, to_core


def _assign(plan: Plan, strategy: str) -> dict[str, np.ndarray]:
    infos = [
        SliceInfo(name, i, t.grid, t.tile, plan.groups[name].view, *plan.slots[name], t.parts)
        for i, (name, t) in enumerate(plan.tilings.items())
    ]
    if strategy == "sequential":
        return sequential_cores(infos)
    limits = {r: plan.ctx.limits.get(r) for r in RESOURCES}
    return packed_cores(infos, limits)


def _traffic(
    graph: Graph,
    plan: Plan,
    terms: list[PairTerm],
    mesh: MeshMapping,
    rates: Mapping[str, float],
    default_rate: float,
) -> Traffic:
    """Rate-weighted traffic between the placed cores and across the host boundary."""
    costs = traffic_costs(terms, mesh.cores, mesh.xyz, mesh.chip)
    to_host, to_core = _host_traffic(graph, plan, rates, default_rate)
    return Traffic(
        packets=costs.packets,
        intra_core_pairs=costs.intra,
        spike_hops=costs.hops,
        chip_crossings=costs.chip_crossings,
        core_to_host_spikes=to_host,
        host_to_core_values=to_core,
        exact=costs.exact,
        partial_sum_packets=costs.partial,
    )


def partition(
    graph: Graph,
    profile: HardwareProfile,
    rates: Mapping[str, float] | None = None,
    strategy: str = "optimized",
    *,
    chips: int | None = None,
    multiplex_batch: bool = False,
    default_rate: float = DEFAULT_RATE,
) -> Placement:
    """Map ``graph``'s neuron groups onto ``profile``'s cores; see the package docstring."""
    if strategy not in STRATEGIES:
        raise PartitionError(f"strategy {strategy!r} is unknown; use one of {STRATEGIES}")
    rates = dict(rates or {})
    plan = plan_tilings(graph, profile, strategy, rates, default_rate, multiplex_batch)
    cores = _assign(plan, strategy)
    counts = chip_count(profile, cores, chips, multiplex_batch)
    terms = pair_terms(graph, plan.groups, plan.tilings, rates, default_rate)
    mesh = map_to_mesh(profile, strategy, terms, cores, counts)
    positions = mesh.positions()
    node_group, host_nodes = _node_groups(graph, plan)
    return Placement(
        profile=profile.name,
        strategy=strategy,
        slices=tuple(_slice_table(graph, plan, n, mesh.cores[n]) for n in plan.tilings),
        positions=positions,
        node_group=node_group,
        host_nodes=host_nodes,
        host_groups=plan.host_groups,
        traffic=_traffic(graph, plan, terms, mesh, rates, default_rate),
        cores_used=len(positions.core),
        chips_used=int(np.count_nonzero(np.bincount(positions.chip))) if len(positions.core) else 0,
        core_lower_bound=lower_bound(graph, plan.groups, plan.tilings, plan.ctx),
        cores_per_chip=mesh.per_chip,
        chip_shape=mesh.shape,
        default_rate=default_rate,
        notes=(*_notes(plan, default_rate, multiplex_batch), *mesh.notes),
    )
