"""Per-op NIR exporters: one function per IR op type, looked up in ``NIR_EXPORTERS``.

NIR has no batch and no time axis: a node's shapes are per sample (the IR per-step shape
without axis 0), and time is implicit (every node runs at every step). Discretisation used
throughout, with dt the duration of one IR time step (default 1, i.e. time in steps):

    NIR LIF:  tau dv/dt = (v_leak - v) + r * I, spike and reset to v_reset
    forward Euler with step dt:  V' = V + (dt / tau) * ((v_leak - V) + r * X)

so the IR LIF (tau_ir in steps) is NIR tau = tau_ir * dt, v_leak = v_reset (0 for SAD), and
r = 1 (decay_input: V + ((v_reset - V) + X) / tau_ir) or r = tau_ir (not decay_input:
V + (v_reset - V) / tau_ir + X). Reset is hard (to v_reset, NIR#63 leaves the mode open); the
IR fires on H - v_threshold >= 0 where NIR writes v > v_threshold (they differ only on exact
equality). Both are written into each LIF node's metadata under ``sad_deploy.*``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, TypeAlias

import nir
import numpy as np

from sad_deploy.errors import ExportError
from sad_deploy.ir.graph import Graph, Node
from sad_deploy.ir.ops import LIF, Add, Affine, AvgPool2d, Conv2d, Heaviside, Linear, Reshape
from sad_deploy.ir.ops_base import Op
from sad_deploy.ir.tensor import TensorMeta, to_numpy

DISCRETISATION = (
    "forward Euler with step dt: V' = V + dt/tau * ((v_leak - V) + r*X); "
    "IR LIF tau (in steps) -> NIR tau = tau*dt, v_leak = v_reset, r = 1 (decay_input) "
    "or r = tau (not decay_input); V_0 = v_reset"
)
RESET_MODE = (
    "hard reset to v_reset after a spike (V = H*(1-S) + v_reset*S); soft reset is not exported"
)
FIRING_RULE = "S = 1[H - v_threshold >= 0] (NIR documents v > v_threshold; equal only on ties)"


class FanIn:
    """Marker result: the node is the sum of its inputs, expressed by NIR fan-in edges."""


FAN_IN = FanIn()


@dataclass(frozen=True, slots=True)
class NirContext:
    """What an exporter may read: the graph and the time step dt."""

    graph: Graph
    dt: float

    def array(self, name: str) -> np.ndarray:
        """A graph parameter as a numpy array (copied, so NIR owns it)."""
        return np.array(to_numpy(self.graph.param(name)))

    def meta(self, node: Node, index: int = 0) -> TensorMeta:
        """The meta of the node's ``index``-th input."""
        return self.graph.meta(node.inputs[index])


NirFn: TypeAlias = Callable[[NirContext, Node], "nir.NIRNode | FanIn"]
"""``(context, node) -> NIR node`` (or ``FAN_IN``); raises ExportError to cut the node."""


def sample_shape(meta: TensorMeta) -> tuple[int, ...]:
    """The per-sample shape NIR uses: the per-step shape without the batch axis."""
    return meta.shape[1:]


def _full(meta: TensorMeta, value: float) -> np.ndarray:
    # float64 so that thresholds such as 0.3 survive the round trip exactly.
    return np.full(sample_shape(meta), value, dtype=np.float64)


def _is_sum_pool(ctx: NirContext, op: Conv2d, channels: int) -> bool:
    """A depthwise all-ones conv without bias is a sum pool (how ``import_nir`` maps one)."""
    w = ctx.array(op.weight)
    return (
        op.bias is None
        and op.groups == channels
        and w.shape[:2] == (channels, 1)
        and op.dilation == (1, 1)
        and bool(np.all(w == 1.0))
    )


def _conv2d(ctx: NirContext, node: Node) -> nir.NIRNode:
    op, x = node.op, ctx.meta(node)
    assert isinstance(op, Conv2d)
    if _is_sum_pool(ctx, op, x.shape[1]):
        k = ctx.graph.param(op.weight).shape[2:]
        return nir.SumPool2d(
            kernel_size=np.array(k), stride=np.array(op.stride), padding=np.array(op.padding)
        )
    w = ctx.array(op.weight)
    bias = ctx.array(op.bias) if op.bias else np.zeros(w.shape[0], w.dtype)
    return nir.Conv2d(
        input_shape=tuple(x.shape[2:]),
        weight=w,
        stride=op.stride,
        padding=op.padding,
        dilation=op.dilation,
        groups=op.groups,
        bias=bias,
        metadata={"sad_deploy.bias": "absent" if op.bias is None else "present"},
    )


def _linear(ctx: NirContext, node: Node) -> nir.NIRNode:
    op, x = node.op, ctx.meta(node)
    assert isinstance(op, Linear)
    if x.ndim != 2:
        raise ExportError(
            f"Linear on a rank-{x.ndim} tensor {list(x.shape)}: NIR Affine/Linear take "
            "(batch, features) only; flatten first"
        )
    if op.bias is None:
        return nir.Linear(weight=ctx.array(op.weight))
    return nir.Affine(weight=ctx.array(op.weight), bias=ctx.array(op.bias))


def _lif(ctx: NirContext, node: Node) -> nir.NIRNode:
    op, x = node.op, ctx.meta(node)
    assert isinstance(op, LIF)
    if op.v_reset is None:
        raise ExportError("soft-reset LIF (v_reset None): NIR LIF only resets to v_reset (NIR#63)")
    if len(node.inputs) != 1:
        raise ExportError("LIF with an initial membrane input v0: NIR has no state inputs")
    meta: dict[str, Any] = {
        "sad_deploy.dt": ctx.dt,
        "sad_deploy.tau_steps": op.tau,
        "sad_deploy.decay_input": "true" if op.decay_input else "false",
        "sad_deploy.reset": "hard",
        "sad_deploy.firing": FIRING_RULE,
        "sad_deploy.discretisation": DISCRETISATION,
    }
    return nir.LIF(
        tau=_full(x, op.tau * ctx.dt),
        r=_full(x, 1.0 if op.decay_input else op.tau),
        v_leak=_full(x, op.v_reset),
        v_threshold=_full(x, op.v_threshold),
        v_reset=_full(x, op.v_reset),
        metadata=meta,
    )


def _heaviside(ctx: NirContext, node: Node) -> nir.NIRNode:
    assert isinstance(node.op, Heaviside)
    return nir.Threshold(threshold=_full(ctx.meta(node), node.op.threshold))


def _avgpool(ctx: NirContext, node: Node) -> nir.NIRNode:
    op = node.op
    assert isinstance(op, AvgPool2d)
    if op.ceil_mode or (not op.count_include_pad and op.padding != (0, 0)):
        raise ExportError("AvgPool2d with ceil_mode or count_include_pad=False: NIR has neither")
    return nir.AvgPool2d(
        kernel_size=np.array(op.kernel_size),
        stride=np.array(op.stride),
        padding=np.array(op.padding),
    )


def _reshape(ctx: NirContext, node: Node) -> nir.NIRNode:
    x, out = sample_shape(ctx.meta(node)), sample_shape(node.meta)
    for start in range(len(x)):
        for end in range(start, len(x)):
            flat = (*x[:start], int(np.prod(x[start : end + 1])), *x[end + 1 :])
            if flat == out and end > start:
                return nir.Flatten(input_type={"input": np.array(x)}, start_dim=start, end_dim=end)
    raise ExportError(f"Reshape {list(x)} -> {list(out)} is no flatten of adjacent axes")


def _affine(ctx: NirContext, node: Node) -> nir.NIRNode:
    op = node.op
    assert isinstance(op, Affine)
    if op.offset != 0.0:
        raise ExportError("Affine with an offset: NIR Scale has no additive term")
    return nir.Scale(scale=_full(node.meta, op.scale))


SUM_KEY = "sad_deploy.op"
"""Metadata key marking a NIR ``Scale(1)`` as the materialised sum of its fan-in (value "Add")."""


def _sum_must_be_a_node(graph: Graph, node: Node) -> bool:
    """Whether flattening the Add into its readers' fan-in would change the arithmetic.

    A NIR fan-in is one flat sum, so an Add read by another Add would be re-associated
    ((a + b) + c becomes a + b + c in edge order, not bitwise the same), and an Add with
    several readers would be recomputed by each of them.
    """
    readers = graph.consumers(node.name)
    uses = len(readers) + len(graph.output_keys(node.name))
    return uses > 1 or any(isinstance(r.op, Add) for r in readers)


def _add(ctx: NirContext, node: Node) -> nir.NIRNode | FanIn:
    a, b = (ctx.meta(node, i) for i in range(2))
    if a.shape != b.shape or a.shape != node.meta.shape or node.inputs[0] == node.inputs[1]:
        raise ExportError("Add with broadcasting or of a value with itself: no NIR fan-in")
    if _sum_must_be_a_node(ctx.graph, node):
        # Scale(1) after the fan-in sum is exact (x * 1 == x) and keeps the sum one value.
        return nir.Scale(scale=_full(node.meta, 1.0), metadata={SUM_KEY: "Add"})
    return FAN_IN


#: Op type -> NIR exporter; a type missing here (Mul, Concat, BatchNorm, host ops, ...) is cut.
NIR_EXPORTERS: Mapping[type[Op], NirFn] = {
    Conv2d: _conv2d,
    Linear: _linear,
    LIF: _lif,
    Heaviside: _heaviside,
    AvgPool2d: _avgpool,
    Reshape: _reshape,
    Affine: _affine,
    Add: _add,
}
