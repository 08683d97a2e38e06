"""``run_quantized``: the bit-exact integer reference of a `QuantizedGraph`.

Core-side nodes (``qgraph.specs``) compute on int64 tensors exactly as their spec's docstring
says (qspec: SynapseSpec, NeuronSpec, GlueSpec; Conversion at the boundary); host nodes run
the float interpreter kernels. Layout as in ``sad_deploy.interpret``: every value held as
(T, *shape); per-step ops fold T into the batch. Deterministic: integer ops are exact and
order-free; the float host kernels are the interpreter's (deterministic on CPU).

A core value read by a host node: spikes cast to that value's IR dtype; a real core value
(a membrane) becomes int * unit in float64, cast to the IR dtype.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from types import MappingProxyType

import torch

from sad_deploy.errors import ExecutionError
from sad_deploy.interpret import (
    Record,
    evaluate,
    from_held,
    interpret,
    last_reads,
    params_as_tensors,
    recorded_names,
    run_node,
    to_held,
)
from sad_deploy.ir import Add, Affine, Cast, Conv2d, Graph, Linear, Node, Sub
from sad_deploy.ir.tensor import Array
from sad_deploy.kernels import KERNELS, TORCH_DTYPES
from sad_deploy.kernels.base import align_ranks
from sad_deploy.quant.intops import align_input, fit_bits, int_conv2d, int_linear
from sad_deploy.quant.lif import IntLIFParams, OverflowCounts, int_lif_run
from sad_deploy.quant.numerics import IntNumerics
from sad_deploy.quant.qspec import (
    Conversion,
    GlueSpec,
    NeuronSpec,
    NodeSpec,
    QuantizedGraph,
    SynapseSpec,
)


@dataclass(frozen=True, slots=True, eq=False)
class QuantizedRun:
    """Result of `run_quantized`.

    ``outputs``: like ``interpret``: {output key: float tensor} plus {"%name": tensor} for the
    recorded values, core values shown as real (spikes as the IR dtype, membranes * unit).
    ``integers``: {"%name": int64 tensor} for the recorded core-side values, raw.
    ``overflows``: core neuron node -> elements that left the current / voltage width.
    ``saturations``: core node -> input elements clamped by a boundary Conversion.
    """

    outputs: Mapping[str, torch.Tensor]
    integers: Mapping[str, torch.Tensor]
    overflows: Mapping[str, OverflowCounts]
    saturations: Mapping[str, int]

    def __post_init__(self) -> None:
        for name in ("outputs", "integers", "overflows", "saturations"):
            object.__setattr__(self, name, MappingProxyType(dict(getattr(self, name))))


def convert(x: torch.Tensor, conv: Conversion, unit: float | None) -> tuple[torch.Tensor, int]:
    """Apply a boundary Conversion to held value ``x`` whose integer unit is ``unit``.

    q = clamp(round_half_even(real / scale), qmin, qmax) * multiplier, real = x (float) or
    x * unit (int); an int with unit == scale, or a 0/1 spike with scale 1, passes unchanged.
    Returns (int64 result, number of clamped elements).
    """
    if not x.is_floating_point() and (unit == conv.scale or (unit is None and conv.scale == 1.0)):
        q = x.long()
    else:
        real = x.double() if unit is None or x.is_floating_point() else x.double() * unit
        q = torch.round(real / conv.scale).long()
    n = int(((q < conv.qmin) | (q > conv.qmax)).sum())
    return q.clamp(conv.qmin, conv.qmax) * conv.multiplier, n


def _synapse(node: Node, spec: SynapseSpec, x: torch.Tensor, params: Mapping[str, torch.Tensor],
             num: IntNumerics) -> torch.Tensor:  # fmt: skip
    """acc = exact int conv/linear; out = acc << (e + act_shift) + bias (SynapseSpec)."""
    op = node.op
    w = params[spec.weight].long()
    exps = torch.tensor(spec.exponents if spec.per_channel else spec.exponents[0])
    if isinstance(op, Conv2d):
        t, n = x.shape[:2]
        acc = int_conv2d(x.flatten(0, 1), w, op.stride, op.padding, op.dilation, op.groups)
        out = align_input(acc, exps, num.act_shift, channel_axis=1)
        out = out.reshape(t, n, *out.shape[1:])
        bias_shape: tuple[int, ...] = (-1, 1, 1)
    else:
        assert isinstance(op, Linear)
        out = align_input(int_linear(x, w), exps, num.act_shift, channel_axis=-1)
        bias_shape = (-1,)
    if spec.bias is not None:
        out = out + params[spec.bias].long().reshape(bias_shape)
    return out


def _lif_params(spec: NeuronSpec) -> IntLIFParams:
    return IntLIFParams(
        spec.tau, spec.v_threshold, spec.du, spec.dv, spec.vth_mantissa, spec.v_th_int,
        spec.v_unit, spec.threshold_error, spec.tau_error,
    )  # fmt: skip


def _neuron(spec: NeuronSpec, ins: tuple[torch.Tensor, ...], num: IntNumerics
            ) -> tuple[torch.Tensor, OverflowCounts]:  # fmt: skip
    """Integer LIF / LIFMembrane / Heaviside (NeuronSpec)."""
    if spec.kind == "Heaviside":
        u, n_u = (
            (ins[0], 0)
            if num.current_bits == 0
            else fit_bits(ins[0], num.current_bits, num.current_overflow)
        )
        return (u >= spec.v_th_int).long(), OverflowCounts(current=n_u)
    v0 = ins[1][0] if len(ins) == 2 else None
    run = int_lif_run(ins[0], _lif_params(spec), num, v0=v0)
    out = run.spikes if spec.kind == "LIF" else run.v.unsqueeze(0)
    return out, run.overflows


def _glue(node: Node, spec: GlueSpec, ins: tuple[torch.Tensor, ...]) -> torch.Tensor:
    """Integer dendrite glue (GlueSpec)."""
    op = node.op
    if isinstance(op, Affine):
        return ins[0] * int(op.scale) + spec.offset_int
    if isinstance(op, Sub):
        a, b = align_ranks(ins)
        return a - b
    if isinstance(op, Add):
        a, b = align_ranks(ins)
        return a + b
    if isinstance(op, Cast):
        return ins[0]
    return KERNELS[type(op)](op, ins, {})  # Concat, Slice, Pad(0): layout only, exact on int64


class _Runner:
    """State of one run: held values, their integer units, counters."""

    def __init__(self, qgraph: QuantizedGraph) -> None:
        assert isinstance(qgraph.numerics, IntNumerics)
        self.q = qgraph
        self.num: IntNumerics = qgraph.numerics
        self.graph: Graph = qgraph.graph
        self.params = params_as_tensors(qgraph.graph)
        self.values: dict[str, torch.Tensor] = {}
        self.units: dict[str, float | None] = {}  # int values only; None = spikes
        self.as_float: dict[str, torch.Tensor] = {}
        self.overflows: dict[str, OverflowCounts] = {}
        self.saturations: dict[str, int] = {}

    def _unit_of(self, spec: NodeSpec) -> float | None:
        """Real value of one integer LSB of a core value (None: a 0/1 spike)."""
        if isinstance(spec, NeuronSpec):
            return spec.v_unit if spec.kind == "LIFMembrane" else None
        group = self.q.groups[spec.group]
        return group.v_unit * group.fold

    def core(self, node: Node) -> None:
        spec = self.q.specs[node.name]
        ins = []
        for i, src in enumerate(node.inputs):
            conv = self.q.conversions.get((node.name, i))
            x = self.values[src]
            if conv is not None:
                x, n = convert(x, conv, self.units.get(src))
                self.saturations[node.name] = self.saturations.get(node.name, 0) + n
            ins.append(x)
        args = tuple(ins)
        if isinstance(spec, SynapseSpec):
            out = _synapse(node, spec, args[0], self.params, self.num)
        elif isinstance(spec, NeuronSpec):
            out, counts = _neuron(spec, args, self.num)
            self.overflows[node.name] = counts
        else:
            out = _glue(node, spec, args)
        self.values[node.name] = out
        self.units[node.name] = self._unit_of(spec)

    def real(self, name: str) -> torch.Tensor:
        """The float (host) view of held value ``name``."""
        x = self.values[name]
        if name not in self.units:  # a host value (graph input or host node), any dtype
            return x
        if name not in self.as_float:
            dtype = TORCH_DTYPES[self.graph.meta(name).dtype]
            unit = self.units[name]
            self.as_float[name] = (x if unit is None else x.double() * unit).to(dtype)
        return self.as_float[name]

    def host(self, node: Node) -> None:
        ins = tuple(self.real(src) for src in node.inputs)
        self.values[node.name] = run_node(node, ins, self.params)

    def drop(self, name: str) -> None:
        self.values.pop(name, None)
        self.as_float.pop(name, None)


def run_quantized(
    qgraph: QuantizedGraph,
    inputs: Mapping[str, Array],
    record: Record = (),
    observe: Callable[[str, torch.Tensor], None] | None = None,
    watch: Collection[str] = (),
) -> QuantizedRun:
    """Run ``qgraph`` on ``inputs``: integers on cores, floats on the host (module docstring).

    ``observe(name, value)`` sees the held float view (``(T, *shape)``) of every node in
    ``watch`` as it is made, for comparisons that must not record every value (official SAD:
    ~9 GB of spikes).
    """
    watched = set(watch) if observe is not None else set()
    graph = qgraph.graph
    if qgraph.is_identity:
        for node, _, out in evaluate(graph, inputs) if watched else ():
            if node.name in watched:
                observe(node.name, out)  # type: ignore[misc]
        return QuantizedRun(interpret(graph, inputs, record=record), {}, {}, {})
    missing = [i.name for i in graph.inputs if i.name not in inputs]
    extra = sorted(set(inputs) - {i.name for i in graph.inputs})
    if missing or extra:
        raise ExecutionError(f"graph inputs missing {missing}, unexpected {extra}")
    recorded = recorded_names(graph, record)
    keep = recorded | set(graph.outputs.values())
    drops = last_reads(graph, keep)
    r = _Runner(qgraph)
    for i in graph.inputs:
        r.values[i.name] = to_held(inputs[i.name], i.meta, f"graph input %{i.name}")
    with torch.no_grad():
        for index, node in enumerate(graph.nodes):
            (r.core if node.name in qgraph.specs else r.host)(node)
            if node.name in watched:
                observe(node.name, r.real(node.name))  # type: ignore[misc]
            for name in drops.get(index, ()):
                r.drop(name)
    outputs = {k: from_held(r.real(v), graph.meta(v)) for k, v in graph.outputs.items()}
    outputs.update({f"%{n}": from_held(r.real(n), graph.meta(n)) for n in sorted(recorded)})
    integers = {
        f"%{n}": from_held(r.values[n], graph.meta(n)) for n in sorted(recorded) if n in r.units
    }
    return QuantizedRun(outputs, integers, r.overflows, r.saturations)


__all__ = ["QuantizedRun", "convert", "run_quantized"]
