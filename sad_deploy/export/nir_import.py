"""``import_nir``: a NIR graph (from snnTorch, Norse, ... or ``export_nir``) as an IR graph.

Time and batch: NIR has neither, so the IR graph gets inputs of shape (batch, *NIR shape)
and ``steps`` time steps (from the arguments, else the ``sad_deploy.*`` graph metadata that
``export_nir`` writes, else batch 1 and an error for steps). Fan-in: several edges into one
node mean their sum, so the importer inserts ``Add`` nodes (in edge order) before the node;
a ``Scale(1)`` that ``export_nir`` marked as a materialised sum becomes that one ``Add`` again.

Discretisation assumed for NIR LIF (continuous time, ``tau dv/dt = (v_leak - v) + r I``),
forward Euler with step dt (the duration of one IR step in the graph's time unit):

    V' = V + (dt / tau) * ((v_leak - V) + r * X), spike when V' - v_threshold >= 0,
    hard reset V = v_reset, V_0 = v_reset.

This is exactly the IR LIF with tau_ir = tau / dt: decay_input when r = 1 and v_leak =
v_reset; not decay_input when r = tau_ir and v_leak = v_reset; otherwise an ``Affine``
X' = r X + (v_leak - v_reset) feeds a decay_input LIF. Per-neuron parameter arrays must be
uniform (the IR LIF has scalar parameters). NIR SumPool2d becomes a depthwise all-ones Conv2d
(the IR has no sum pool; on a core it is exactly that); weights are cast to float32.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeAlias

import nir
import numpy as np

from sad_deploy.errors import GraphError, UnsupportedOpError
from sad_deploy.export.nir_nodes import SUM_KEY
from sad_deploy.ir.builder import GraphBuilder
from sad_deploy.ir.graph import Graph
from sad_deploy.ir.ops import LIF, Add, Affine, AvgPool2d, Conv2d, Heaviside, Linear, Reshape
from sad_deploy.ir.tensor import Kind, TensorMeta


@dataclass(frozen=True, slots=True)
class ImportContext:
    """The builder being filled and the time step used to discretise NIR time constants."""

    builder: GraphBuilder
    dt: float

    def param(self, key: str, field: str, value: np.ndarray) -> str:
        """Add ``value`` (as float32) as parameter ``key.field``."""
        return self.builder.param(f"{key}.{field}", np.asarray(value, np.float32).copy())


ImportFn: TypeAlias = Callable[[ImportContext, str, Any, str], str]
"""``(context, NIR key, NIR node, IR input value) -> IR value`` for one NIR node type."""


def uniform(key: str, field: str, value: Any) -> float:
    """The single value of a per-neuron parameter array (UnsupportedOpError if they differ)."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.size == 0 or not np.all(arr == arr.flat[0]):
        raise UnsupportedOpError(
            f"NIR node {key!r}: {field} differs across neurons; the IR's neuron ops have one "
            "value per node; split the population or average the parameter"
        )
    return float(arr.flat[0])


def _pair(value: Any) -> tuple[int, int]:
    arr = np.atleast_1d(np.asarray(value)).astype(int)
    return (int(arr[0]), int(arr[-1]))


def _meta_str(node: Any, key: str) -> str | None:
    value = (node.metadata or {}).get(key)
    return value.decode() if isinstance(value, bytes) else None if value is None else str(value)


def _conv_padding(key: str, node: Any) -> tuple[int, int]:
    if isinstance(node.padding, str | bytes):
        mode = node.padding.decode() if isinstance(node.padding, bytes) else node.padding
        if mode == "valid":
            return (0, 0)
        span = [
            d * (k - 1) for d, k in zip(_pair(node.dilation), node.weight.shape[2:], strict=True)
        ]
        if any(s % 2 for s in span):
            raise UnsupportedOpError(f"NIR Conv2d {key!r}: 'same' padding is asymmetric here")
        return (span[0] // 2, span[1] // 2)
    return _pair(node.padding)


def _conv2d(ctx: ImportContext, key: str, node: Any, x: str) -> str:
    bias = np.asarray(node.bias)
    absent = _meta_str(node, "sad_deploy.bias") == "absent" or not np.any(bias)
    op = Conv2d(
        weight=ctx.param(key, "weight", node.weight),
        bias=None if absent else ctx.param(key, "bias", bias),
        stride=_pair(node.stride),
        padding=_conv_padding(key, node),
        dilation=_pair(node.dilation),
        groups=int(node.groups),
    )
    return ctx.builder.add(key, op, [x], source=f"nir:{key}")


def _sum_pool(ctx: ImportContext, key: str, node: Any, x: str) -> str:
    c = ctx.builder.meta(x).shape[1]
    kh, kw = _pair(node.kernel_size)
    weight = ctx.param(key, "weight", np.ones((c, 1, kh, kw)))
    op = Conv2d(weight=weight, stride=_pair(node.stride), padding=_pair(node.padding), groups=c)
    return ctx.builder.add(key, op, [x], source=f"nir:{key} (SumPool2d)")


def _avg_pool(ctx: ImportContext, key: str, node: Any, x: str) -> str:
    op = AvgPool2d(
        kernel_size=_pair(node.kernel_size), stride=_pair(node.stride), padding=_pair(node.padding)
    )
    return ctx.builder.add(key, op, [x], source=f"nir:{key}")


def _affine(ctx: ImportContext, key: str, node: Any, x: str) -> str:
    bias = getattr(node, "bias", None)
    op = Linear(
        weight=ctx.param(key, "weight", node.weight),
        bias=None if bias is None else ctx.param(key, "bias", bias),
    )
    return ctx.builder.add(key, op, [x], source=f"nir:{key}")


def _lif(ctx: ImportContext, key: str, node: Any, x: str) -> str:
    tau = uniform(key, "tau", node.tau) / ctx.dt
    r, v_leak = uniform(key, "r", node.r), uniform(key, "v_leak", node.v_leak)
    v_reset = uniform(key, "v_reset", node.v_reset)
    v_th = uniform(key, "v_threshold", node.v_threshold)
    decay = _meta_str(node, "sad_deploy.decay_input")
    if v_leak == v_reset and r == tau and (decay == "false" or (decay is None and r != 1.0)):
        op = LIF(tau=tau, v_threshold=v_th, v_reset=v_reset, decay_input=False)
        return ctx.builder.add(key, op, [x], source=f"nir:{key}")
    if r != 1.0 or v_leak != v_reset:
        # tau dv/dt = (v_leak - v) + r I  ==  decay_input LIF on X' = r X + (v_leak - v_reset).
        scaled = Affine(scale=r, offset=v_leak - v_reset)
        x = ctx.builder.add(f"{key}.input", scaled, [x], source=f"nir:{key} (r, v_leak)")
    op = LIF(tau=tau, v_threshold=v_th, v_reset=v_reset, decay_input=True)
    return ctx.builder.add(key, op, [x], source=f"nir:{key}")


def _threshold(ctx: ImportContext, key: str, node: Any, x: str) -> str:
    op = Heaviside(threshold=uniform(key, "threshold", node.threshold))
    return ctx.builder.add(key, op, [x], source=f"nir:{key}")


def _flatten(ctx: ImportContext, key: str, node: Any, x: str) -> str:
    meta = ctx.builder.meta(x)
    sample = meta.shape[1:]
    start, end = int(node.start_dim) % len(sample), int(node.end_dim) % len(sample)
    shape = (*sample[:start], int(np.prod(sample[start : end + 1])), *sample[end + 1 :])
    return ctx.builder.add(key, Reshape(shape=(meta.shape[0], *shape)), [x], source=f"nir:{key}")


def _scale(ctx: ImportContext, key: str, node: Any, x: str) -> str:
    op = Affine(scale=uniform(key, "scale", node.scale))
    return ctx.builder.add(key, op, [x], source=f"nir:{key}")


#: NIR node type -> importer; other types (IF, LI, CubaLIF, Delay, Conv1d, ...) are refused.
NIR_IMPORTERS: Mapping[type, ImportFn] = {
    nir.Conv2d: _conv2d,
    nir.SumPool2d: _sum_pool,
    nir.AvgPool2d: _avg_pool,
    nir.Affine: _affine,
    nir.Linear: _affine,
    nir.LIF: _lif,
    nir.Threshold: _threshold,
    nir.Flatten: _flatten,
    nir.Scale: _scale,
}


def _order(graph: nir.NIRGraph) -> list[str]:
    """Node keys in topological order (Kahn, ties in insertion order); cycles are refused."""
    preds = {k: [a for a, b in graph.edges if b == k] for k in graph.nodes}
    done: dict[str, None] = {}
    while len(done) < len(preds):
        ready = [k for k, ps in preds.items() if k not in done and all(p in done for p in ps)]
        if not ready:
            stuck = sorted(set(preds) - set(done))
            raise UnsupportedOpError(
                f"NIR graph has a cycle through {stuck}: recurrent NIR graphs are not supported "
                "(the IR is feed-forward within a step); unroll the recurrence"
            )
        done.update(dict.fromkeys(ready))
    return list(done)


def _graph_meta(graph: nir.NIRGraph, name: str) -> float | None:
    value = (graph.metadata or {}).get(f"sad_deploy.{name}")
    return None if value is None else float(value)


def _fan_in(b: GraphBuilder, key: str, values: list[str]) -> str:
    """The sum of ``values`` (NIR fan-in), as a chain of Add nodes in edge order."""
    if not values:
        raise GraphError(f"NIR node {key!r} has no incoming edge; connect it or remove it")
    total = values[0]
    for i, value in enumerate(values[1:]):
        total = b.add(b.fresh(f"{key}.fanin{i}"), Add(), [total, value], source=f"nir:{key} fan-in")
    return total


def import_nir(
    source: nir.NIRGraph | str | Path,
    *,
    steps: int | None = None,
    batch: int | None = None,
    dt: float | None = None,
    input_kind: Kind | None = None,
) -> Graph:
    """Build a verified IR graph from a NIR graph or a NIR file.

    Args:
        source: a ``nir.NIRGraph`` or the path of a NIR HDF5 file.
        steps: time steps of every input (default: the graph's ``sad_deploy.steps``).
        batch: batch size (default: ``sad_deploy.batch``, else 1).
        dt: duration of one IR step in the graph's time unit (default ``sad_deploy.dt``, else
            1); snnTorch writes dt = 1e-4 s.
        input_kind: kind of the inputs (default: each Input's ``sad_deploy.kind``, else real).
    """
    graph = nir.read(str(source)) if isinstance(source, str | Path) else source
    steps = steps or _int(_graph_meta(graph, "steps"))
    if steps is None:
        raise GraphError("NIR graphs carry no time length; pass import_nir(..., steps=T)")
    batch = batch or _int(_graph_meta(graph, "batch")) or 1
    ctx = ImportContext(GraphBuilder(), dt or _graph_meta(graph, "dt") or 1.0)
    values: dict[str, str] = {}
    for key in _order(graph):
        node = graph.nodes[key]
        ins = [values[a] for a, b in graph.edges if b == key]
        if isinstance(node, nir.Input):
            kind: Kind = input_kind or (
                "spike" if _meta_str(node, "sad_deploy.kind") == "spike" else "real"
            )
            shape = tuple(int(d) for d in np.asarray(node.input_type["input"]).reshape(-1))
            name = _ir_name(key, node)
            values[key] = ctx.builder.input(
                name, TensorMeta((batch, *shape), "float32", kind, steps)
            )
        elif isinstance(node, nir.Output):
            exported_key = _meta_str(node, "sad_deploy.output")
            out_key = exported_key if exported_key not in (None, "cut") else key
            name = re.sub(r"[^A-Za-z0-9_.:/\-\[\]]", "_", key)
            ctx.builder.output(str(out_key), _fan_in(ctx.builder, name, ins))
        else:
            values[key] = _import_node(ctx, key, node, ins)
    return ctx.builder.build()


def _is_sum(node: Any, ins: list[str]) -> bool:
    """``export_nir``'s materialised sum: a Scale(1) marked as an Add, fed by two edges."""
    return (
        isinstance(node, nir.Scale)
        and _meta_str(node, SUM_KEY) == "Add"
        and len(ins) == 2
        and bool(np.all(np.asarray(node.scale) == 1.0))
    )


def _import_node(ctx: ImportContext, key: str, node: Any, ins: list[str]) -> str:
    """One NIR compute node as IR nodes (its fan-in summed first); returns its IR value."""
    name = _ir_name(key, node)
    if _is_sum(node, ins):  # the Add itself, with its operands in their original order
        return ctx.builder.add(name, Add(), ins, source=f"nir:{key} (fan-in sum)")
    fn = NIR_IMPORTERS.get(type(node))
    if fn is None:
        supported = ", ".join(sorted(t.__name__ for t in NIR_IMPORTERS))
        raise UnsupportedOpError(
            f"NIR node {key!r} of type {type(node).__name__} has no IR mapping "
            f"(supported: {supported}, plus Input/Output)"
        )
    return fn(ctx, name, node, _fan_in(ctx.builder, name, ins))


def _ir_name(key: str, node: Any) -> str:
    """The IR name of a NIR node: the exported name if recorded, else the key made valid."""
    return _meta_str(node, "sad_deploy.name") or re.sub(r"[^A-Za-z0-9_.:/\-\[\]]", "_", key)


def _int(value: float | None) -> int | None:
    return None if value is None else int(value)
