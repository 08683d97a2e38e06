"""The graph: nodes in topological order, named inputs, named outputs and parameters.

Values are named: every graph input and every node defines one value, under its own name, in a
single namespace. Node inputs and graph outputs refer to values by name. ``Graph`` is immutable
(tuples and read-only mapping views); edit a graph by building a new one (``GraphBuilder``,
``rewrite``). Parameter arrays are shared, never copied: do not mutate them in place.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from sad_deploy.errors import GraphError
from sad_deploy.ir.ops_base import Op
from sad_deploy.ir.tensor import Array, TensorMeta, array_dtype, array_shape, to_numpy


@dataclass(frozen=True, slots=True)
class Node:
    """One op application: ``name = op(*inputs)`` with output ``meta``.

    ``source`` is where the tracer found it, "module.path (file.py:123)"; errors quote it.
    ``group`` names the neuron node (LIF/Heaviside) whose neuron group the node belongs to,
    as annotated by the ``group_neurons`` pass; "" when the node is in no group.
    """

    name: str
    op: Op
    inputs: tuple[str, ...]
    meta: TensorMeta
    source: str = ""
    group: str = ""

    def where(self) -> str:
        """'node %name (source)', the location used in error messages."""
        return f"node %{self.name}" + (f" ({self.source})" if self.source else "")


@dataclass(frozen=True, slots=True)
class GraphInput:
    """A value fed in from outside the graph."""

    name: str
    meta: TensorMeta


def arrays_equal(a: Array, b: Array) -> bool:
    """Bitwise equality of two parameter arrays (dtype, shape and bytes)."""
    if array_dtype(a) != array_dtype(b) or array_shape(a) != array_shape(b):
        return False
    return bool(to_numpy(a).tobytes() == to_numpy(b).tobytes())


@dataclass(frozen=True, slots=True, eq=False)
class Graph:
    """An immutable IR graph; ``nodes`` are in topological order (``verify`` checks it).

    ``outputs`` maps an output key (e.g. "segmentation") to a value name.
    """

    nodes: tuple[Node, ...]
    inputs: tuple[GraphInput, ...]
    outputs: Mapping[str, str]
    params: Mapping[str, Array]
    _index: Mapping[str, int] = field(init=False, repr=False)
    _inputs_by_name: Mapping[str, GraphInput] = field(init=False, repr=False)
    _consumers: Mapping[str, tuple[str, ...]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "nodes", tuple(self.nodes))
        set_(self, "inputs", tuple(self.inputs))
        set_(self, "outputs", MappingProxyType(dict(self.outputs)))
        set_(self, "params", MappingProxyType(dict(self.params)))
        # First occurrence wins so lookups are defined even before verify() rejects duplicates.
        index: dict[str, int] = {}
        consumers: dict[str, list[str]] = {}
        for i, node in enumerate(self.nodes):
            index.setdefault(node.name, i)
            for name in dict.fromkeys(node.inputs):
                consumers.setdefault(name, []).append(node.name)
        set_(self, "_index", MappingProxyType(index))
        set_(self, "_inputs_by_name", MappingProxyType({i.name: i for i in self.inputs}))
        set_(self, "_consumers", MappingProxyType({k: tuple(v) for k, v in consumers.items()}))

    def __iter__(self) -> Iterator[Node]:
        """Iterate the nodes in topological order."""
        return iter(self.nodes)

    def __len__(self) -> int:
        return len(self.nodes)

    def __contains__(self, name: object) -> bool:
        """True when ``name`` is a node or a graph input."""
        return name in self._index or name in self._inputs_by_name

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Graph):
            return NotImplemented
        return (
            self.nodes == other.nodes
            and self.inputs == other.inputs
            and list(self.outputs.items()) == list(other.outputs.items())
            and self.params.keys() == other.params.keys()
            and all(arrays_equal(v, other.params[k]) for k, v in self.params.items())
        )

    __hash__: Any = None

    def node(self, name: str) -> Node:
        """The node named ``name``; GraphError if there is none."""
        i = self._index.get(name)
        if i is None:
            raise GraphError(
                f"no node named {name!r} in the graph"
                + ("; it is a graph input" if name in self._inputs_by_name else "")
                + "; check the name against format_graph(graph)"
            )
        return self.nodes[i]

    def get(self, name: str) -> Node | None:
        """The node named ``name``, or None (also None for graph inputs)."""
        i = self._index.get(name)
        return None if i is None else self.nodes[i]

    def position(self, name: str) -> int:
        """Index of the named node in ``nodes`` (its topological position)."""
        self.node(name)
        return self._index[name]

    def is_input(self, name: str) -> bool:
        """True when ``name`` is a graph input."""
        return name in self._inputs_by_name

    def meta(self, name: str) -> TensorMeta:
        """The meta of a value: a node's output or a graph input."""
        if name in self._inputs_by_name:
            return self._inputs_by_name[name].meta
        return self.node(name).meta

    def consumers(self, name: str) -> tuple[Node, ...]:
        """Nodes that read value ``name`` (each once, in topological order)."""
        return tuple(self.nodes[self._index[n]] for n in self._consumers.get(name, ()))

    def output_keys(self, name: str) -> tuple[str, ...]:
        """Graph output keys bound to value ``name``."""
        return tuple(k for k, v in self.outputs.items() if v == name)

    def producers(self, node: Node) -> tuple[Node | None, ...]:
        """The node behind each input of ``node`` (None for a graph input)."""
        return tuple(self.get(name) for name in node.inputs)

    def param(self, name: str) -> Array:
        """The parameter named ``name``; GraphError if absent."""
        if name not in self.params:
            raise GraphError(f"no parameter named {name!r}; check Graph.params")
        return self.params[name]

    def evolve(
        self,
        *,
        nodes: tuple[Node, ...] | None = None,
        inputs: tuple[GraphInput, ...] | None = None,
        outputs: Mapping[str, str] | None = None,
        params: Mapping[str, Array] | None = None,
    ) -> Graph:
        """A copy with the given parts replaced (not verified)."""
        return Graph(
            nodes=self.nodes if nodes is None else nodes,
            inputs=self.inputs if inputs is None else inputs,
            outputs=self.outputs if outputs is None else outputs,
            params=self.params if params is None else params,
        )
