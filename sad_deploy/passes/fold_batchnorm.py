"""``fold_batchnorm``: fold an inference BatchNorm into the Conv2d/Linear that feeds it.

With s = gamma / sqrt(running_var + eps) per output channel o (computed in float64, then cast
to the weight's dtype):

    W'[o] = W[o] * s[o]        b'[o] = (b[o] - running_mean[o]) * s[o] + beta[o]

so BN(conv(x; W, b)) = conv(x; W', b') up to float rounding (spikes downstream may flip).
That rounding is why it is a deployment lowering (``passes.DEPLOY_LOWERING``, run and measured
by ``sad_deploy.pipeline.lower``) and not one of the value-preserving default passes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from sad_deploy.errors import PassError
from sad_deploy.ir.builder import rewrite
from sad_deploy.ir.graph import Graph, Node
from sad_deploy.ir.ops_base import Op
from sad_deploy.ir.ops_elementwise import BatchNorm
from sad_deploy.ir.ops_synapse import Conv2d, Linear
from sad_deploy.ir.tensor import Array, TensorMeta, to_numpy
from sad_deploy.passes.edit import fresh_name, like, unused_params

#: Producer op type -> whether BN's channel axis 1 is the producer's output-feature axis.
FOLDABLE: dict[type[Op], Callable[[TensorMeta], bool]] = {
    Conv2d: lambda meta: True,
    Linear: lambda meta: meta.ndim == 2,
}


def _folded(graph: Graph, producer: Node, bn: BatchNorm) -> tuple[np.ndarray, np.ndarray]:
    """(W', b') in float64."""
    op = producer.op
    assert isinstance(op, Conv2d | Linear)
    w = to_numpy(graph.param(op.weight)).astype(np.float64)
    channels = w.shape[0]

    def vec(name: str | None, default: float) -> np.ndarray:
        if name is None:
            return np.full(channels, default)
        return to_numpy(graph.param(name)).astype(np.float64)

    scale = vec(bn.weight, 1.0) / np.sqrt(vec(bn.running_var, 0.0) + bn.eps)
    bias = (vec(op.bias, 0.0) - vec(bn.running_mean, 0.0)) * scale + vec(bn.bias, 0.0)
    return w * scale.reshape(-1, *([1] * (w.ndim - 1))), bias


def _refusal(graph: Graph, producer: Node, bn: Node) -> str | None:
    """Why the fold would change another reader of the producer, or None."""
    readers = [n.name for n in graph.consumers(producer.name) if n.name != bn.name]
    if readers:
        return f"it also feeds {readers}"
    keys = graph.output_keys(producer.name)
    if keys:
        return f"it is bound to graph outputs {list(keys)}"
    return None


def _site(graph: Graph, bn: Node, strict: bool) -> Node | None:
    """The foldable producer of BN node ``bn``, or None (PassError when strict and shared)."""
    producer = graph.get(bn.inputs[0])
    if producer is None or type(producer.op) not in FOLDABLE:
        return None  # after an Add, a pool or a graph input: nothing to fold into
    if not FOLDABLE[type(producer.op)](producer.meta):
        return None
    why = _refusal(graph, producer, bn)
    if why is None:
        return producer
    if strict:
        raise PassError(
            f"fold_batchnorm: cannot fold {bn.where()} into {producer.where()} because {why}; "
            "folding would change those values (duplicate the conv or run non-strict to skip)"
        )
    return None


def fold_batchnorm(graph: Graph, *, strict: bool = False) -> Graph:
    """Fold every BatchNorm whose input is a Conv2d (or a rank-2 Linear) read by it alone.

    Precondition: the graph verifies. A BatchNorm whose producer has other readers or is a
    graph output is left in place, or raises PassError when ``strict``; one after any other op
    (an Add, a graph input, a Linear on rank > 2) is left. The folded node keeps the conv's name
    and source and reads new parameters ``<conv>.folded_weight`` / ``<conv>.folded_bias``.
    """
    while True:  # a BN -> BN chain folds one BN per round
        folded = _fold_once(graph, strict)
        if folded is graph:
            return graph
        graph = folded


def _fold_once(graph: Graph, strict: bool) -> Graph:
    replace: dict[str, list[Node]] = {}
    redirect: dict[str, str] = {}
    new_params: dict[str, Array | None] = {}
    stale: list[str] = []
    taken = set(graph.params)
    for bn in graph.nodes:
        if not isinstance(bn.op, BatchNorm):
            continue
        producer = _site(graph, bn, strict)
        if producer is None:
            continue
        op = producer.op
        assert isinstance(op, Conv2d | Linear)
        weight, bias = _folded(graph, producer, bn.op)
        w_name = fresh_name(taken, f"{producer.name}.folded_weight")
        b_name = fresh_name(taken | {w_name}, f"{producer.name}.folded_bias")
        taken |= {w_name, b_name}
        reference = graph.param(op.weight)
        new_params[w_name], new_params[b_name] = like(reference, weight), like(reference, bias)
        new_op = dataclasses.replace(op, weight=w_name, bias=b_name)
        replace[producer.name] = [dataclasses.replace(producer, op=new_op)]  # keeps its group
        replace[bn.name] = []
        redirect[bn.name] = producer.name
        stale += [*op.param_names(), *bn.op.param_names()]
    if not replace:
        return graph
    folded = rewrite(graph, replace=replace, redirect=redirect, params=new_params)
    return rewrite(folded, params=unused_params(folded, stale))
