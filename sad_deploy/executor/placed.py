"""``PlacedSites``: the executor's view of a Placement (sides, element splits, spike routing,
input-channel parts).

Element splits and routing tables are built once per node on first use (``tiles``); counts
of all time steps of a node are then a few array reductions. Only the latest node's are kept:
the executor asks for each node's while it runs that node, and at official size on a
4.6 M-core placement the tables of all nodes would hold GBs.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from sad_deploy.counts import CoreId
from sad_deploy.executor.parts import PartCounter
from sad_deploy.executor.routing import Geometry
from sad_deploy.executor.sites import Side
from sad_deploy.executor.split import Splitter
from sad_deploy.executor.tiles import Router, router_dests
from sad_deploy.hwprofile import HardwareProfile
from sad_deploy.ir import Graph
from sad_deploy.partition import Placement, find_groups

T = TypeVar("T")


def _latest(cache: dict[str, T], node: str, build: Callable[[str], T]) -> T:
    """``build(node)``, kept until another node is asked for."""
    if node not in cache:
        cache.clear()
        cache[node] = build(node)
    return cache[node]


class PlacedSites:
    """Sites of a placed graph (see ``sad_deploy.executor.routing`` and ``tiles``)."""

    def __init__(self, graph: Graph, placement: Placement, profile: HardwareProfile) -> None:
        self.graph, self.placement = graph, placement
        self.tables = {t.group: t for t in placement.slices}
        self.groups = find_groups(graph).by_name()
        self.geo = Geometry(placement, profile)
        self._splitters: dict[str, Splitter | None] = {}
        self._routers: dict[str, Router | None] = {}
        self._parts: dict[str, PartCounter | None] = {}
        self._order = {n.name: i for i, n in enumerate(graph.nodes)}

    def _group(self, node: str) -> str | None:
        group = self.placement.node_group.get(node)
        return group if group in self.tables else None

    def side(self, node: str) -> Side:
        """host, core or route (spike glue) for node ``node``."""
        group = self.placement.node_group.get(node)
        if group == "<routing>":
            return "route"
        return "core" if group in self.tables else "host"

    def core(self, node: str) -> CoreId:
        """The first core of the node's group; the host for host nodes."""
        group = self._group(node)
        return None if group is None else int(self.tables[group].cores[0])

    def splitter(self, node: str) -> Splitter | None:
        """Per-core sums of a placed neuron or synapse node's per-element counts."""
        return _latest(self._splitters, node, self._build_splitter)

    def _build_splitter(self, node: str) -> Splitter | None:
        group = self._group(node)
        if group is None:
            return None
        return Splitter.of(self.graph, node, self.tables[group], self.groups[group])

    def router(self, node: str) -> Router | None:
        """Routing of a placed neuron group's spikes (None: it sends no packets)."""
        return _latest(self._routers, node, self._build)

    def _build(self, node: str) -> Router | None:
        if self._group(node) != node:
            return None
        dests = router_dests(self.groups, self.tables, node)
        if not dests:
            return None
        return Router(self.graph, self.tables[node], dests, self.geo)

    def parts(self, node: str) -> PartCounter | None:
        """Per-part counts of a synapse op of a group split by input channel (None: unsplit)."""
        return _latest(self._parts, node, self._build_parts)

    def _build_parts(self, node: str) -> PartCounter | None:
        group = self._group(node)
        table = None if group is None else self.tables[group]
        if table is None or table.parts == 1 or node not in dict(table.splits):
            return None
        split = self.splitter(node)
        assert split is not None
        ops = [op for op, _ in table.splits]
        shape = self.graph.meta(table.group).shape
        merged = len(ops) > 1 and all(self.graph.meta(op).shape == shape for op in ops)
        last = node == max(ops, key=self._order.__getitem__)
        return PartCounter(self.graph, node, table, split, self.geo, last, merged)
