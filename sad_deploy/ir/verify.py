"""``verify(graph)``: the IR's invariants, checked in one pass; the first violation raises.

Checked: value names (valid, unique across inputs and nodes), topological order, every input
defined, op types known, referenced parameters present with an allowed dtype, parameter shapes
and output metas re-inferred and equal to the stored ones (shape, dtype, kind, steps),
outputs bound to defined values, and neuron-group annotations (``Node.group``) consistent.
"""

from __future__ import annotations

import re

from sad_deploy.errors import GraphError, UnsupportedOpError
from sad_deploy.ir.graph import Graph, Node
from sad_deploy.ir.infer import infer_meta
from sad_deploy.ir.ops import OP_TYPES
from sad_deploy.ir.ops_base import NeuronOp, Op
from sad_deploy.ir.ops_neuron import LIF, Heaviside
from sad_deploy.ir.tensor import DTYPES, TensorMeta, array_dtype

#: Allowed value and parameter names: no spaces or characters the text dump uses as syntax.
NAME_RE = re.compile(r"^[A-Za-z0-9_.:/\-\[\]]+$")


def verify(graph: Graph) -> None:
    """Raise ``GraphError`` (what, where, how to fix) unless ``graph`` is well formed."""
    metas: dict[str, TensorMeta] = {}
    for graph_input in graph.inputs:
        where = f"graph input %{graph_input.name}"
        _check_name(graph_input.name, where)
        if not isinstance(graph_input.meta, TensorMeta):
            raise GraphError(f"{where}: meta is {graph_input.meta!r}; give it a TensorMeta")
        _claim(metas, graph_input.name, where)
        metas[graph_input.name] = graph_input.meta
    _check_params(graph)
    later = {n.name for n in graph.nodes}
    for node in graph.nodes:
        _check_node(graph, node, metas, later)
        metas[node.name] = node.meta
    _check_outputs(graph, metas)
    _check_groups(graph)


def _check_name(name: object, where: str) -> None:
    if not isinstance(name, str) or not NAME_RE.match(name):
        raise GraphError(
            f"{where}: name {name!r} is not a valid value name; use letters, digits and _.:/-[]"
        )


def _claim(metas: dict[str, TensorMeta], name: str, where: str) -> None:
    if name in metas:
        raise GraphError(
            f"{where}: name {name!r} is defined twice; give every input and node a unique name"
        )


def _check_params(graph: Graph) -> None:
    for name, value in graph.params.items():
        where = f"parameter {name!r}"
        _check_name(name, where)
        if not hasattr(value, "shape") or not hasattr(value, "dtype"):
            raise GraphError(f"{where}: is a {type(value).__name__}; store a numpy array or tensor")
        dtype = array_dtype(value)
        if dtype not in DTYPES:
            raise GraphError(f"{where}: dtype {dtype} is not supported; cast it to one of {DTYPES}")


def _check_node(graph: Graph, node: Node, metas: dict[str, TensorMeta], later: set[str]) -> None:
    where = node.where()
    _check_name(node.name, where)
    _claim(metas, node.name, where)
    if not isinstance(node.op, Op) or OP_TYPES.get(type(node.op).__name__) is not type(node.op):
        raise GraphError(
            f"{where}: op {node.op!r} is not a registered IR op; use a class of sad_deploy.ir.ops"
        )
    if not isinstance(node.inputs, tuple):
        raise GraphError(f"{where}: inputs must be a tuple of value names, got {node.inputs!r}")
    for value in node.inputs:
        if value not in metas:
            why = (
                "is produced by a later node; reorder the nodes topologically (toposort)"
                if value in later
                else "is not defined; add its producer or a graph input"
            )
            raise GraphError(f"{where}: input %{value} {why}")
    for field, pname in node.op.param_refs().items():
        if pname not in graph.params:
            raise GraphError(
                f"{where}: {node.op.type_name}.{field} refers to parameter {pname!r}, which is "
                "missing from graph.params; add it or fix the name"
            )
    try:
        inferred = infer_meta(node.op, [metas[v] for v in node.inputs], graph.params, where)
    except UnsupportedOpError as exc:
        raise GraphError(str(exc)) from None
    if inferred != node.meta:
        raise GraphError(
            f"{where}: stored meta {_show(node.meta)} differs from inferred {_show(inferred)}; "
            "rebuild the node with GraphBuilder.add or run reinfer(graph)"
        )


def _check_outputs(graph: Graph, metas: dict[str, TensorMeta]) -> None:
    if not graph.outputs:
        raise GraphError("graph has no outputs; bind at least one with GraphBuilder.output")
    for key, value in graph.outputs.items():
        if value not in metas:
            raise GraphError(
                f"graph output {key!r} refers to %{value}, which is not defined; "
                "bind it to an input or node name"
            )


def _check_groups(graph: Graph) -> None:
    """Each group is headed by a LIF/Heaviside node of its name; members feed it alone."""
    # A member's value is folded into the group's dendrites, so no one else may read it.
    for node in graph.nodes:
        if not node.group:
            continue
        where = f"{node.where()}: group %{node.group}"
        head = graph.get(node.group)
        if head is None or not isinstance(head.op, LIF | Heaviside) or head.group != head.name:
            raise GraphError(
                f"{where} is not a LIF/Heaviside node annotated as its own group; "
                "re-run the group_neurons pass after editing the graph"
            )
        if isinstance(node.op, LIF | Heaviside) and node.group != node.name:
            raise GraphError(f"{where}: a LIF/Heaviside node heads its own group, no other")
        if isinstance(node.op, NeuronOp):
            continue
        others = [c.name for c in graph.consumers(node.name) if c.group != node.group]
        if others or graph.output_keys(node.name):
            raise GraphError(
                f"{where}: the node is also read by {others or 'a graph output'}, outside its "
                "group; re-run the group_neurons pass after editing the graph"
            )


def _show(meta: TensorMeta) -> str:
    return f"{meta.kind} {list(meta.shape)} x{meta.steps} {meta.dtype}"
