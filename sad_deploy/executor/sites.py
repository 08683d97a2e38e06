"""Where each node runs (host, a core, the routing fabric) and how its counts split over cores.

``Sites`` is what the executor asks of a placement. ``VirtualSites`` is the no-placement case:
host ops on the host, everything else on one virtual core 0, no routing.
``sad_deploy.executor.placed.PlacedSites`` derives the same answers from a ``Placement``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal, Protocol

from sad_deploy.counts import CoreId
from sad_deploy.ir import Graph, HostOp

if TYPE_CHECKING:
    from sad_deploy.executor.parts import PartCounter
    from sad_deploy.executor.split import Splitter
    from sad_deploy.executor.tiles import Router

Side = Literal["host", "core", "route"]
"""host: the host CPU; core: neuromorphic cores; route: spike glue (copies, no compute)."""

VIRTUAL_CORE = 0


class Sites(Protocol):
    """Placement questions the executor asks (one object per run)."""

    def side(self, node: str) -> Side:
        """Where node ``node`` runs."""
        ...

    def core(self, node: str) -> CoreId:
        """The single core of a node whose elements are not split (host: None)."""
        ...

    def splitter(self, node: str) -> Splitter | None:
        """Per-core sums of the node's per-element counts, or None for ``core(node)``."""
        ...

    def router(self, node: str) -> Router | None:
        """Packets, hops and crossings of a neuron node's spikes (None: no packets)."""
        ...

    def parts(self, node: str) -> PartCounter | None:
        """Per-part counts of a synapse op of a group split by input channel (None: unsplit)."""
        ...


class VirtualSites:
    """No placement: host ops on the host, all else on core 0, no packets."""

    def __init__(self, graph: Graph) -> None:
        self._host = {n.name for n in graph.nodes if isinstance(n.op, HostOp)}

    def side(self, node: str) -> Side:
        """Host ops run on the host, everything else on the virtual core."""
        return "host" if node in self._host else "core"

    def core(self, node: str) -> CoreId:
        """Core 0, or the host for host ops."""
        return None if node in self._host else VIRTUAL_CORE

    def splitter(self, node: str) -> Splitter | None:
        """Never split: one core."""
        return None

    def router(self, node: str) -> Router | None:
        """No routing on one virtual core."""
        return None

    def parts(self, node: str) -> PartCounter | None:
        """Nothing is split on one virtual core."""
        return None
