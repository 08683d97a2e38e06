"""``group_neurons``: annotate every node with the neuron group that later maps onto cores.

A neuron group is one ``LIF`` or ``Heaviside`` node (its neurons are the elements of its
per-step tensor, batch included; time is multiplexed). It also holds the synapse ops and the
glue that only it reads, folded into its dendrites, and the ``LIFMembrane`` read-outs of its
neurons (they add none). The pass writes the group's neuron-node name into ``Node.group`` of
each member; the partitioner, the quantizer and the executor read the groups from there
(``partition.find_groups``), so this module is the one place the grouping rules live.

Walking back from the neuron's input through *glue* (linear per-step ops without weights of
their own: ``GLUE``) gives the group's dendritic terms:

* ``synapse``: a ``Conv2d``/``Linear`` whose output only this group reads (its weights are
  stored on the group's cores); the walk goes on through its input;
* ``core``: spikes of another neuron group (packets between cores);
* ``host``: a value only the host can provide: a graph input, a host op, a non-linear op, a
  real-valued resampling (bilinear upsampling would multiply a conv's fan-in), a real value
  read by several consumers (it must be materialised), or the real input of a synapse op.

A real value is folded into a dendrite (becomes a member) only while this group is its sole
reader; spike values are routing, shared freely, and belong to no group.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, TypeAlias

from sad_deploy.errors import PartitionError, PassError
from sad_deploy.ir.graph import Graph, Node
from sad_deploy.ir.ops_base import Op, SynapseOp
from sad_deploy.ir.ops_elementwise import Add, Affine, BatchNorm, Cast, Sub
from sad_deploy.ir.ops_layout import Concat, Pad, Slice
from sad_deploy.ir.ops_neuron import LIF, Heaviside, LIFMembrane
from sad_deploy.ir.ops_pool import Upsample

#: Linear per-step glue: spikes pass through it as routing, real values fold into a dendrite.
#: (``partition.intervals.BACKWARD`` must map every one of them; a test checks it.)
GLUE: tuple[type[Op], ...] = (BatchNorm, Affine, Cast, Add, Sub, Pad, Slice, Concat, Upsample)
#: Glue folded into a dendrite on real values: all but the (bilinear) resampling.
DENDRITE_GLUE: tuple[type[Op], ...] = tuple(t for t in GLUE if t is not Upsample)
#: The ops that head a group (``LIFMembrane`` reads an LIF's neurons out and joins its group).
NEURON_TYPES: tuple[type[Op], ...] = (LIF, Heaviside)
MAX_TERMS = 512

TermKind = Literal["synapse", "core", "host"]


@dataclass(frozen=True, slots=True)
class Step:
    """One op on a path: the path enters input ``index`` of node ``node``."""

    node: str
    index: int


@dataclass(frozen=True, slots=True)
class Term:
    """A dendritic contribution: a synapse op (``value`` = its node) or a source value.

    ``path`` leads from the group's neuron input back to ``value``; for sources behind a
    synapse op the path includes the step through the synapse op.
    """

    kind: TermKind
    value: str
    path: tuple[Step, ...]


#: (node, reader) -> whether the node's value is folded into the walked group's dendrite.
Owns: TypeAlias = Callable[[Node, str], bool]


class _Walker:
    """Collects the terms and members of one group's dendrite (a fresh walker per group)."""

    def __init__(self, graph: Graph, neuron: Node, owns: Owns) -> None:
        self.graph, self.neuron, self.owns = graph, neuron, owns
        self.terms: list[Term] = []
        self.owned: list[str] = []

    def _add(self, kind: TermKind, value: str, path: tuple[Step, ...]) -> None:
        if len(self.terms) >= MAX_TERMS:
            raise PartitionError(
                f"layer {self.neuron.where()} has more than {MAX_TERMS} dendritic paths; "
                "simplify the glue between its synapses and neurons (e.g. run the graph passes)"
            )
        self.terms.append(Term(kind, value, path))

    def walk(self, value: str, path: tuple[Step, ...], reader: str, pre: bool) -> None:
        """Classify ``value`` (read by node ``reader``) and recurse through glue.

        ``pre``: the value feeds a synapse op's input or spike routing, where a real value
        is never folded (it reaches the synapses as graded host input).
        """
        node = self.graph.get(value)
        if node is None:
            self._add("host", value, path)
        elif isinstance(node.op, NEURON_TYPES):
            self._add("core", node.name, path)
        elif not _view_ok(self.graph, node):
            self._add("host", value, path)
        elif node.meta.kind == "spike" and isinstance(node.op, GLUE):
            self._recurse(node, path, pre=True)
        elif pre or not self.owns(node, reader):
            self._add("host", value, path)
        elif isinstance(node.op, SynapseOp):
            self.owned.append(node.name)
            self._add("synapse", node.name, path)
            through = (*path, Step(node.name, 0))
            x = node.inputs[0]
            if self.graph.meta(x).kind == "spike":
                self.walk(x, through, node.name, pre=True)
            else:
                self._add("host", x, through)
        elif isinstance(node.op, DENDRITE_GLUE):
            self.owned.append(node.name)
            self._recurse(node, path, pre=False)
        else:
            self._add("host", value, path)

    def _recurse(self, node: Node, path: tuple[Step, ...], pre: bool) -> None:
        for i, x in enumerate(node.inputs):
            self.walk(x, (*path, Step(node.name, i)), node.name, pre)


def _view_ok(graph: Graph, node: Node) -> bool:
    """Glue and synapse ops are folded only on rank-2/4 tensors with same-rank inputs."""
    rank = len(node.meta.shape)
    return rank in (2, 4) and all(len(graph.meta(x).shape) == rank for x in node.inputs)


def dendrite(graph: Graph, neuron: Node, owns: Owns) -> tuple[tuple[Term, ...], tuple[str, ...]]:
    """The dendritic terms of ``neuron``'s group and its synapse/glue members, in walk order.

    ``owns`` decides membership: the pass's privacy rule, or a grouped graph's annotation.
    """
    walker = _Walker(graph, neuron, owns)
    walker.walk(neuron.inputs[0], (), neuron.name, pre=False)
    return tuple(walker.terms), tuple(dict.fromkeys(walker.owned))


def annotated(neuron: str) -> Owns:
    """Membership as a grouped graph records it: the node's ``group`` is ``neuron``."""
    return lambda node, _reader: node.group == neuron


def is_grouped(graph: Graph) -> bool:
    """True when ``graph`` carries neuron-group annotations (``group_neurons`` ran on it)."""
    return any(node.group for node in graph.nodes)


def membrane_owners(graph: Graph) -> dict[str, str]:
    """LIFMembrane node -> the LIF node with the same fields and inputs."""

    def key(node: Node) -> tuple[object, ...]:
        op = node.op
        assert isinstance(op, LIF | LIFMembrane)
        return (op.tau, op.v_threshold, op.v_reset, op.decay_input, node.inputs)

    lifs: dict[tuple[object, ...], str] = {}
    for node in graph.nodes:
        if isinstance(node.op, LIF):
            lifs.setdefault(key(node), node.name)
    return {
        node.name: lifs[key(node)]
        for node in graph.nodes
        if isinstance(node.op, LIFMembrane) and key(node) in lifs
    }


def _private(graph: Graph, neuron: str, readers: set[str]) -> Owns:
    """The pass's rule: a value joins the group while only the group reads it."""

    def owns(node: Node, reader: str) -> bool:
        if graph.output_keys(node.name):
            return False
        allowed = readers if reader == neuron else {reader}
        return {c.name for c in graph.consumers(node.name)} <= allowed

    return owns


def _with_group(node: Node, group: str) -> Node:
    return node if node.group == group else dataclasses.replace(node, group=group)


def group_neurons(graph: Graph) -> Graph:
    """Set ``Node.group`` of every node: its neuron group's head, or "" (see module docstring).

    Precondition: the graph verifies; run it last, after the passes that change structure
    (membership follows readers, so dead readers must be gone). Values are unchanged; earlier
    annotations are replaced; running it twice gives the same graph.
    """
    owners = membrane_owners(graph)
    members: dict[str, list[str]] = {}
    for mem, lif in owners.items():
        members.setdefault(lif, []).append(mem)
    group_of: dict[str, str] = {}
    for node in graph.nodes:
        if not isinstance(node.op, NEURON_TYPES):
            continue
        readers = {node.name, *members.get(node.name, ())}
        _, owned = dendrite(graph, node, _private(graph, node.name, readers))
        for name in (node.name, *owned, *members.get(node.name, ())):
            if group_of.setdefault(name, node.name) != node.name:
                raise PassError(
                    f"group_neurons: {graph.node(name).where()} is claimed by the groups of "
                    f"%{group_of[name]} and %{node.name}; this is a bug in group_neurons"
                )
    nodes = tuple(_with_group(n, group_of.get(n.name, "")) for n in graph.nodes)
    return graph if nodes == graph.nodes else graph.evolve(nodes=nodes)
