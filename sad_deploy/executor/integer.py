"""Integer execution of a ``QuantizedGraph``: core nodes in the profile's integers, exact.

Semantics are the quantizer's (``sad_deploy.quant.qspec``; reference ``run_quantized``), built
from its public kernels: boundary ``convert``, exact ``int_conv2d``/``int_linear``,
``align_input``, ``int_lif_step`` (one step at a time, state explicit), ``fit_bits``. The event
backend scatters int64 weights per spike (``event``), which is exact, so both backends give
bitwise the same integers and counts. Host nodes read core values as floats: spikes cast to
the value's IR dtype, other integers times their unit (float64, then the IR dtype).
"""

from __future__ import annotations

from collections.abc import Mapping

import torch

from sad_deploy.executor.nodes import (
    Context,
    Inputs,
    dense_synapse_counts,
    event_synapse,
    neuron_counts_of,
    step_counts,
)
from sad_deploy.executor.state import neuron_key
from sad_deploy.ir import Add, Affine, Cast, Conv2d, Linear, Node, Sub
from sad_deploy.kernels import KERNELS, TORCH_DTYPES
from sad_deploy.kernels.base import align_ranks
from sad_deploy.quantize import (
    GlueSpec,
    IntLIFParams,
    IntNumerics,
    NeuronSpec,
    NodeSpec,
    OverflowCounts,
    QuantizedGraph,
    SynapseSpec,
    align_input,
    convert,
    fit_bits,
    int_conv2d,
    int_lif_step,
    int_linear,
)


class IntegerValues:
    """Integer units of core values and their float views for host readers."""

    def __init__(self, qgraph: QuantizedGraph) -> None:
        assert isinstance(qgraph.numerics, IntNumerics)
        self.q = qgraph
        self.num: IntNumerics = qgraph.numerics
        self.units: dict[str, float | None] = {}  # core values only; None = 0/1 spikes
        self.overflows: dict[str, OverflowCounts] = {}
        self.saturations: dict[str, int] = {}

    def unit_of(self, spec: NodeSpec) -> float | None:
        """Real value of one integer LSB of a core value (None: a 0/1 spike)."""
        if isinstance(spec, NeuronSpec):
            return spec.v_unit if spec.kind == "LIFMembrane" else None
        group = self.q.groups[spec.group]
        return group.v_unit * group.fold

    def real(self, ctx: Context, name: str, x: torch.Tensor) -> torch.Tensor:
        """The float view of held value ``name`` (host values pass unchanged)."""
        if name not in self.units:
            return x
        dtype = TORCH_DTYPES[ctx.graph.meta(name).dtype]
        unit = self.units[name]
        return (x if unit is None else x.double() * unit).to(dtype)

    def core_inputs(self, node: Node, ins: Inputs) -> Inputs:
        """Inputs of a core node with the boundary conversions applied."""
        out = []
        for i, (src, x) in enumerate(zip(node.inputs, ins, strict=True)):
            conv = self.q.conversions.get((node.name, i))
            if conv is not None:
                x, n = convert(x, conv, self.units.get(src))
                self.saturations[node.name] = self.saturations.get(node.name, 0) + n
            out.append(x)
        return tuple(out)


def _accumulate(ctx: Context, node: Node, spec: SynapseSpec, x: torch.Tensor) -> torch.Tensor:
    """The exact integer synaptic sums (T, *out shape), event-driven or dense."""
    op = node.op
    assert isinstance(op, Conv2d | Linear)
    w = ctx.params[spec.weight].long()
    if ctx.backend == "event" and spec.input_kind == "spike":
        return event_synapse(ctx, node, w, None, x, torch.int64)
    dense_synapse_counts(ctx, node, x, spec.input_kind == "spike")
    if isinstance(op, Conv2d):
        t, n = x.shape[:2]
        acc = int_conv2d(x.flatten(0, 1), w, op.stride, op.padding, op.dilation, op.groups)
        return acc.reshape(t, n, *acc.shape[1:])
    return int_linear(x, w)


def _synapse(ctx: Context, ints: IntegerValues, node: Node, spec: SynapseSpec, ins: Inputs
             ) -> torch.Tensor:  # fmt: skip
    """out = align_input(acc, e, act_shift) + bias (SynapseSpec)."""
    acc = _accumulate(ctx, node, spec, ins[0])
    exps = torch.tensor(spec.exponents if spec.per_channel else spec.exponents[0])
    conv = isinstance(node.op, Conv2d)
    # In place: ``acc`` is this node's fresh sum (GBs of int64 in the official encoder stem).
    out = align_input(acc, exps, ints.num.act_shift, channel_axis=2 if conv else -1, inplace=True)
    if spec.bias is not None:  # in place: ``out`` is this node's own tensor
        out += ctx.params[spec.bias].long().reshape((-1, 1, 1) if conv else (-1,))
    ctx.owned.add(node.name)  # a view of a fresh kernel result: its one reader may overwrite it
    return out


def _lif_params(spec: NeuronSpec) -> IntLIFParams:
    return IntLIFParams(
        spec.tau, spec.v_threshold, spec.du, spec.dv, spec.vth_mantissa, spec.v_th_int,
        spec.v_unit, spec.threshold_error, spec.tau_error,
    )  # fmt: skip


def _lif(ctx: Context, ints: IntegerValues, node: Node, spec: NeuronSpec, ins: Inputs
         ) -> torch.Tensor:  # fmt: skip
    """Integer LIF step by step from v0 (converted input, given state, or 0).

    The spikes overwrite an input nothing else reads (a boundary conversion's result, or a
    temporary held value): at official size each is GBs of int64.
    """
    key = neuron_key(node)
    membrane = spec.kind == "LIFMembrane"
    if membrane and key in ctx.membranes:
        return ctx.membranes[key].unsqueeze(0)
    x, params = ins[0], _lif_params(spec)
    v = ins[1][0] if len(ins) == 2 else ctx.state_in.get(node.name)
    v = torch.zeros(x.shape[1:], dtype=torch.int64) if v is None else v
    fresh = (node.name, 0) in ints.q.conversions
    in_place = not membrane and (fresh or ctx.can_overwrite(node.inputs[0], node))
    # a membrane node's spikes go nowhere: no buffer for them
    spikes = None if membrane else x if in_place else torch.empty_like(x)
    active = torch.empty(x.shape, dtype=torch.bool)
    total = OverflowCounts()
    for t in range(x.shape[0]):
        torch.ne(x[t], 0, out=active[t])
        s, v, counts = int_lif_step(x[t], v, params, ints.num)
        if spikes is not None:
            spikes[t] = s
        total = total + counts
    ints.overflows[node.name] = total
    ctx.membranes[key] = v
    if spikes is None:  # these neurons update, but send nothing
        step_counts(ctx, node, active, torch.zeros_like(active))
        return v.unsqueeze(0)
    if in_place:
        ctx.owned.add(node.name)
    ctx.state_out[node.name] = v
    fired = spikes != 0
    step_counts(ctx, node, active.logical_or_(fired), fired)
    return spikes


def _heaviside(ctx: Context, ints: IntegerValues, node: Node, spec: NeuronSpec, ins: Inputs
               ) -> torch.Tensor:  # fmt: skip
    num = ints.num
    u, n_u = (
        (ins[0], 0) if num.current_bits == 0 else fit_bits(ins[0], num.current_bits,
                                                            num.current_overflow)
    )  # fmt: skip
    ints.overflows[node.name] = OverflowCounts(current=n_u)
    spikes = (u >= spec.v_th_int).long()
    neuron_counts_of(ctx, node, ins[0], spikes)
    return spikes


def _glue(node: Node, spec: GlueSpec, ins: Inputs) -> torch.Tensor:
    """Integer dendrite glue (GlueSpec)."""
    op = node.op
    if isinstance(op, Affine):
        return ins[0] * int(op.scale) + spec.offset_int
    if isinstance(op, Add | Sub):
        a, b = align_ranks(ins)
        return a + b if isinstance(op, Add) else a - b
    if isinstance(op, Cast):
        return ins[0]
    return KERNELS[type(op)](op, ins, {})  # Concat, Slice, Pad(0): layout only, exact


def run_core(ctx: Context, ints: IntegerValues, node: Node, ins: Inputs) -> torch.Tensor:
    """One core node of a quantized graph in integers; counts as the float path does."""
    spec = ints.q.specs[node.name]
    args = ints.core_inputs(node, ins)
    if isinstance(spec, SynapseSpec):
        out = _synapse(ctx, ints, node, spec, args)
    elif isinstance(spec, NeuronSpec):
        out = (_heaviside if spec.kind == "Heaviside" else _lif)(ctx, ints, node, spec, args)
    else:
        out = _glue(node, spec, args)
    ints.units[node.name] = ints.unit_of(spec)
    return out


def host_inputs(ctx: Context, ints: IntegerValues, node: Node, ins: Inputs) -> Inputs:
    """Float views of a host node's inputs."""
    return tuple(ints.real(ctx, src, x) for src, x in zip(node.inputs, ins, strict=True))


OverflowTable = Mapping[str, OverflowCounts]
