"""``format_graph``: the deterministic text dump of a graph (the golden format of tracing tests).

Layout, one item per line::

    input %x : real [1,3,8,8] x4
    %conv = Conv2d(w=conv.weight, padding=1) (%x) : real -> real [1,4,8,8] x4
    output out = %conv
    param conv.weight [4,3,3,3] float32

Op fields are written generically: parameter fields first as ``field=param.name`` (``w``, ``b``,
``mean``, ``var`` for weight, bias and BN running stats; absent optional parameters are left
out), then every other field whose value differs from its default; equal pairs of spatial
fields collapse to one number (stride=2).
Metas read ``kind [shape]``, then ``xT`` when steps > 1 and the dtype when it is not float32.
A node in a neuron group (``group_neurons``) ends with `` @%<neuron node>``.
Params are listed sorted by name.
"""

from __future__ import annotations

import dataclasses
import math

from sad_deploy.ir.graph import Graph, Node
from sad_deploy.ir.ops_base import Op
from sad_deploy.ir.tensor import TensorMeta, array_dtype, array_shape

_SHORT = {"weight": "w", "bias": "b", "running_mean": "mean", "running_var": "var"}
_COLLAPSE = frozenset({"stride", "padding", "dilation", "kernel_size", "output_size"})


def format_value(value: object) -> str:
    """Deterministic text of one op field value (tuples in parentheses, floats by repr)."""
    if isinstance(value, tuple):
        return "(" + ",".join(format_value(v) for v in value) + ")"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else str(value)
    return str(value)


def format_op(op: Op) -> str:
    """``Type(field=value, ...)`` with parameter fields first and default-valued fields omitted."""
    parts = [f"{_SHORT.get(field, field)}={name}" for field, name in op.param_refs().items()]
    for f in dataclasses.fields(op):  # type: ignore[arg-type]
        if f.name in op.PARAMS:
            continue
        value = getattr(op, f.name)
        if f.default is not dataclasses.MISSING and value == f.default:
            continue
        if f.name in _COLLAPSE and isinstance(value, tuple) and len(set(value)) == 1:
            value = value[0]
        parts.append(f"{f.name}={format_value(value)}")
    return f"{op.type_name}({', '.join(parts)})"


def format_meta(meta: TensorMeta) -> str:
    """``kind [d0,d1,...]`` plus `` xT`` when timed and the dtype when not float32."""
    text = f"{meta.kind} [{','.join(map(str, meta.shape))}]"
    if meta.steps > 1:
        text += f" x{meta.steps}"
    if meta.dtype != "float32":
        text += f" {meta.dtype}"
    return text


def format_node(graph: Graph, node: Node, *, sources: bool = False) -> str:
    """One node line: ``%name = Op(...) (%in, ...) : in kinds -> out meta [@%group]``."""
    ins = ", ".join(f"%{v}" for v in node.inputs)
    kinds = ",".join(graph.meta(v).kind if v in graph else "?" for v in node.inputs)
    arrow = f"{kinds} -> " if kinds else "-> "
    line = f"%{node.name} = {format_op(node.op)} ({ins}) : {arrow}{format_meta(node.meta)}"
    if node.group:
        line += f" @%{node.group}"
    if sources and node.source:
        line += f"  # {node.source}"
    return line


def format_graph(graph: Graph, *, sources: bool = False, params: bool = True) -> str:
    """The whole graph as text: inputs, nodes (in order), outputs, then params sorted by name.

    ``sources`` appends each node's source location; leave it off for golden files (line
    numbers move when code is edited).
    """
    lines = [f"input %{i.name} : {format_meta(i.meta)}" for i in graph.inputs]
    lines += [format_node(graph, n, sources=sources) for n in graph.nodes]
    lines += [f"output {key} = %{value}" for key, value in graph.outputs.items()]
    if params:
        for name in sorted(graph.params):
            value = graph.params[name]
            shape = ",".join(map(str, array_shape(value)))
            lines.append(f"param {name} [{shape}] {array_dtype(value)}")
    return "\n".join(lines) + "\n"
