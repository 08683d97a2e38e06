"""Neuron groups as the partitioner sees them, read from the ``group_neurons`` annotation.

The grouping rules (which synapse ops and glue join a neuron's dendrites, which values are
core spikes or host input) live in ``sad_deploy.passes.group_neurons``, the last pass of
``DEFAULT_PIPELINE``; ``find_groups`` reads its ``Node.group`` annotation and collects each
group's dendritic terms and shape. A graph that did not run the pipeline is grouped by that
pass first, so every caller sees the same groups.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sad_deploy.errors import PartitionError
from sad_deploy.ir import Graph, LIFMembrane
from sad_deploy.partition.intervals import view4
from sad_deploy.passes.group_neurons import (
    NEURON_TYPES,
    Step,
    Term,
    annotated,
    dendrite,
    group_neurons,
    is_grouped,
)

__all__ = ["GroupSet", "NeuronGroup", "Step", "Term", "find_groups"]


@dataclass(frozen=True, slots=True)
class NeuronGroup:
    """One neuron node with its dendritic terms; ``view`` is its (N, C, H, W) shape."""

    name: str
    view: tuple[int, int, int, int]
    rank: int
    steps: int
    terms: tuple[Term, ...]
    owned: tuple[str, ...]
    source: str = ""

    @property
    def neurons(self) -> int:
        """Neurons of the group: N * C * H * W."""
        n, c, h, w = self.view
        return n * c * h * w

    def where(self) -> str:
        """The layer name used in errors: the neuron node and its source."""
        return self.name + (f" ({self.source})" if self.source else "")

    def host_terms(self) -> tuple[Term, ...]:
        """Terms whose value comes from the host."""
        return tuple(t for t in self.terms if t.kind == "host")


@dataclass(frozen=True, slots=True)
class GroupSet:
    """All neuron groups of a graph, in topological order, and the membrane read-out owners."""

    groups: tuple[NeuronGroup, ...]
    membrane_owner: dict[str, str] = field(default_factory=dict)

    def by_name(self) -> dict[str, NeuronGroup]:
        """Group name -> group."""
        return {g.name: g for g in self.groups}


def find_groups(graph: Graph) -> GroupSet:
    """Every neuron group of ``graph`` with its dendritic terms, in topological order.

    Reads the ``group_neurons`` annotation (running that pass first on an ungrouped graph).
    """
    if not is_grouped(graph):
        graph = group_neurons(graph)
    owners = {n.name: n.group for n in graph.nodes if isinstance(n.op, LIFMembrane) and n.group}
    groups: list[NeuronGroup] = []
    for node in graph.nodes:
        if not isinstance(node.op, NEURON_TYPES):
            continue
        view = view4(node.meta.shape)
        if view is None:
            raise PartitionError(
                f"layer {node.where()} has a rank-{len(node.meta.shape)} tensor "
                f"{list(node.meta.shape)}; the partitioner maps rank-2 (N, F) and rank-4 "
                "(N, C, H, W) neuron tensors; reshape it in the graph before partitioning"
            )
        terms, owned = dendrite(graph, node, annotated(node.name))
        readouts = sorted(m for m, lif in owners.items() if lif == node.name)
        groups.append(
            NeuronGroup(
                name=node.name,
                view=view,
                rank=len(node.meta.shape),
                steps=node.meta.steps,
                terms=terms,
                owned=tuple(dict.fromkeys((*owned, *readouts))),
                source=node.source,
            )
        )
    return GroupSet(tuple(groups), owners)
