"""Building and editing graphs: ``GraphBuilder`` for the tracer and passes, and pure edit helpers.

Every helper returns a new ``Graph``; none mutates its argument.
"""

from __future__ import annotations

import dataclasses
import heapq
from collections.abc import Mapping, Sequence

from sad_deploy.errors import GraphError
from sad_deploy.ir.graph import Graph, GraphInput, Node
from sad_deploy.ir.infer import infer_meta
from sad_deploy.ir.ops_base import Op
from sad_deploy.ir.tensor import Array, TensorMeta
from sad_deploy.ir.verify import verify


class GraphBuilder:
    """Incremental graph construction with shape/kind inference at every ``add``.

    Example::

        b = GraphBuilder()
        x = b.input("x", TensorMeta((1, 3, 8, 8), "float32", "real"))
        b.param("conv.weight", w)
        y = b.add("conv", Conv2d(weight="conv.weight", padding=(1, 1)), [x], source="conv")
        b.output("out", y)
        graph = b.build()
    """

    def __init__(self) -> None:
        self._inputs: list[GraphInput] = []
        self._nodes: list[Node] = []
        self._params: dict[str, Array] = {}
        self._outputs: dict[str, str] = {}
        self._metas: dict[str, TensorMeta] = {}

    @classmethod
    def from_graph(cls, graph: Graph, *, nodes: bool = True) -> GraphBuilder:
        """A builder holding ``graph``'s inputs and params (and nodes and outputs if ``nodes``)."""
        builder = cls()
        for graph_input in graph.inputs:
            builder.input(graph_input.name, graph_input.meta)
        builder._params.update(graph.params)
        if nodes:
            for node in graph.nodes:
                builder._append(node)
            builder._outputs.update(graph.outputs)
        return builder

    def __contains__(self, name: object) -> bool:
        """True when ``name`` is already a value (input or node)."""
        return name in self._metas

    def input(self, name: str, meta: TensorMeta) -> str:
        """Declare a graph input; returns its name."""
        self._claim(name, "graph input")
        self._inputs.append(GraphInput(name, meta))
        self._metas[name] = meta
        return name

    def param(self, name: str, value: Array, *, replace: bool = False) -> str:
        """Add a parameter (``replace`` allows overwriting one); returns its name."""
        if name in self._params and not replace and self._params[name] is not value:
            raise GraphError(
                f"parameter {name!r} is already defined; pick another name or pass replace=True"
            )
        self._params[name] = value
        return name

    def add(self, name: str, op: Op, inputs: Sequence[str], *, source: str = "") -> str:
        """Append node ``name = op(*inputs)``, inferring its meta; returns ``name``."""
        inputs = tuple(inputs)
        where = f"node %{name}" + (f" ({source})" if source else "")
        for value in inputs:
            if value not in self._metas:
                raise GraphError(
                    f"{where}: input {value!r} is not defined yet; add its producer first"
                )
        meta = infer_meta(op, [self._metas[v] for v in inputs], self._params, where)
        return self._append(Node(name, op, inputs, meta, source))

    def fresh(self, base: str) -> str:
        """A value name not used yet: ``base``, else ``base.1``, ``base.2``, ..."""
        if base not in self._metas:
            return base
        i = 1
        while f"{base}.{i}" in self._metas:
            i += 1
        return f"{base}.{i}"

    def output(self, key: str, value: str) -> None:
        """Bind graph output ``key`` to value ``value``."""
        if value not in self._metas:
            raise GraphError(f"output {key!r}: value {value!r} is not defined; add it first")
        self._outputs[key] = value

    def meta(self, name: str) -> TensorMeta:
        """The meta of a value added so far."""
        if name not in self._metas:
            raise GraphError(f"value {name!r} is not defined in this builder")
        return self._metas[name]

    def build(self, *, check: bool = True) -> Graph:
        """The graph built so far (verified unless ``check`` is False)."""
        graph = Graph(tuple(self._nodes), tuple(self._inputs), self._outputs, self._params)
        if check:
            verify(graph)
        return graph

    def _append(self, node: Node) -> str:
        self._claim(node.name, node.where())
        self._nodes.append(node)
        self._metas[node.name] = node.meta
        return node.name

    def _claim(self, name: str, what: str) -> None:
        if name in self._metas:
            raise GraphError(f"{what}: name {name!r} is already used; use builder.fresh(name)")


def _resolve(redirect: Mapping[str, str], name: str) -> str:
    seen = {name}
    while name in redirect:
        name = redirect[name]
        if name in seen:
            raise GraphError(f"redirect has a cycle through {name!r}; remove one of its entries")
        seen.add(name)
    return name


def rewrite(
    graph: Graph,
    *,
    replace: Mapping[str, Sequence[Node]] | None = None,
    redirect: Mapping[str, str] | None = None,
    params: Mapping[str, Array | None] | None = None,
    outputs: Mapping[str, str] | None = None,
) -> Graph:
    """Edit a graph: the workhorse of passes. The result is re-sorted, not re-verified.

    Args:
        graph: the graph to edit.
        replace: node name -> nodes put in its place (an empty sequence deletes the node).
        redirect: value name -> value name; every node input and graph output reading the key
            reads the value instead (chains are followed). Applied to replacement nodes too.
        params: parameter name -> new array, or None to delete it.
        outputs: the new output mapping (before redirection); default: the old one.
    """
    replace, redirect = replace or {}, redirect or {}
    for name in redirect:
        _resolve(redirect, name)  # reject cycles even where nothing reads them
    missing = [name for name in replace if graph.get(name) is None]
    if missing:
        raise GraphError(f"rewrite: cannot replace unknown nodes {missing}; check the names")
    nodes: list[Node] = []
    for node in graph.nodes:
        for new in replace.get(node.name, (node,)):
            ins = tuple(_resolve(redirect, name) for name in new.inputs)
            nodes.append(new if ins == new.inputs else dataclasses.replace(new, inputs=ins))
    new_params = dict(graph.params)
    for name, value in (params or {}).items():
        if value is None:
            new_params.pop(name, None)
        else:
            new_params[name] = value
    outs = graph.outputs if outputs is None else outputs
    result = graph.evolve(
        nodes=tuple(nodes),
        outputs={k: _resolve(redirect, v) for k, v in outs.items()},
        params=new_params,
    )
    return toposort(result)


def toposort(graph: Graph) -> Graph:
    """Reorder nodes topologically; ties keep the current order (a valid order is unchanged)."""
    position = {n.name: i for i, n in enumerate(graph.nodes)}
    if len(position) != len(graph.nodes):
        raise GraphError("cannot order a graph with duplicate node names; run verify(graph)")
    known = position.keys() | {i.name for i in graph.inputs}
    waiting: dict[int, int] = {}
    readers: dict[str, list[int]] = {}
    for i, node in enumerate(graph.nodes):
        unknown = [v for v in node.inputs if v not in known]
        if unknown:
            raise GraphError(f"{node.where()}: inputs {unknown} are never defined; fix the edit")
        deps = {v for v in node.inputs if v in position}
        waiting[i] = len(deps)
        for v in deps:
            readers.setdefault(v, []).append(i)
    heap = [i for i, count in waiting.items() if count == 0]
    heapq.heapify(heap)
    order: list[int] = []
    while heap:
        i = heapq.heappop(heap)
        order.append(i)
        for j in readers.get(graph.nodes[i].name, ()):
            waiting[j] -= 1
            if waiting[j] == 0:
                heapq.heappush(heap, j)
    if len(order) != len(graph.nodes):
        stuck = next(graph.nodes[i] for i, count in waiting.items() if count > 0)
        raise GraphError(f"{stuck.where()}: its inputs form a cycle; check the edit")
    if order == sorted(order):
        return graph
    return graph.evolve(nodes=tuple(graph.nodes[i] for i in order))


def reinfer(graph: Graph) -> Graph:
    """Recompute every node's meta from its inputs (after a pass changed dtypes or shapes)."""
    metas = {i.name: i.meta for i in graph.inputs}
    nodes: list[Node] = []
    for node in graph.nodes:
        if any(i not in metas for i in node.inputs):
            raise GraphError(f"{node.where()}: inputs {node.inputs} are not all defined before it")
        meta = infer_meta(node.op, [metas[i] for i in node.inputs], graph.params, node.where())
        metas[node.name] = meta
        nodes.append(node if meta == node.meta else dataclasses.replace(node, meta=meta))
    return graph.evolve(nodes=tuple(nodes))


def prune(graph: Graph) -> Graph:
    """Drop nodes no output depends on and parameters no node uses (inputs are kept)."""
    live = set(graph.outputs.values())
    kept: list[Node] = []
    for node in reversed(graph.nodes):
        if node.name in live:
            kept.append(node)
            live.update(node.inputs)
    kept.reverse()
    used = {p for n in kept for p in n.op.param_names()}
    return graph.evolve(
        nodes=tuple(kept), params={k: v for k, v in graph.params.items() if k in used}
    )
