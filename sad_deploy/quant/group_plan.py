"""Per-group scale planning: which exponent n each core neuron group may use, and why.

For group G with base b (LIF: v_threshold; Heaviside: |threshold| or 1), fold f (tau for a
decay-input LIF, else 1), v_unit(n) = b 2^-n / 2^a (a = act_shift), the limits on n are

    threshold  theta / v_unit = 2^(n + a) needs a mantissa 2^(n + a - shift) < 2^mantissa_bits
               (a Heaviside below 0 needs it as a compartment bias instead)
    voltage    max|v| / v_unit < 2^(voltage_bits - 1 - headroom), max|v| <= max(theta, max|X|)
               (|V| never exceeds max(theta, max|X|) for H = (1 - 1/tau) V + X / tau; tau max|X|
               without decay_input), from calibration
    current    (max|X| / f) / v_unit < 2^(current_bits - 1 - headroom)
    weights    max|W s_in / f| <= M 2^e_max b 2^-n  for each synapse (M = weight_max)
    bias       max|bias / f| / v_unit <= (2^(bias_mantissa_bits - 1) - 1) 2^(2^bias_exp_bits - 1)

and n_max is the smallest of them; a larger n is a finer grid (less rounding error).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import torch

from sad_deploy.errors import QuantizationError
from sad_deploy.ir import (
    LIF,
    Add,
    Affine,
    BatchNorm,
    Cast,
    Concat,
    Graph,
    Heaviside,
    LIFMembrane,
    Node,
    Pad,
    Slice,
    Sub,
    SynapseOp,
)
from sad_deploy.partition import NeuronGroup
from sad_deploy.quant.graph_calib import is_signed, stat
from sad_deploy.quant.numerics import IntNumerics
from sad_deploy.quant.qspec import CalibrationStats

N_CAP = 40
"""Upper bound on n: finer grids buy nothing once every error is far below float32's."""

INT_GLUE = (Add, Sub, Cast, Slice, Concat, Pad, Affine)
"""Dendrite glue with an integer form (qspec.GlueSpec)."""


@dataclass(frozen=True, slots=True)
class GroupPlan:
    """What one core group allows: base, fold, members and the limits on n."""

    name: str
    where: str
    members: tuple[str, ...]
    base: float
    fold: float
    n_min: int
    limits: Mapping[str, int] = field(default_factory=dict)
    v_absmax: float = 0.0  # calibrated bound on |v| in real units

    @property
    def n_max(self) -> int:
        """The largest n every limit allows."""
        return min([N_CAP, *self.limits.values()])


def payload_range(
    stats: CalibrationStats, name: str, num: IntNumerics, where: str
) -> tuple[int, int]:
    """(qmin, qmax) of real value ``name`` sent as a graded spike: signed iff it went negative."""
    bits = num.graded_spike_bits
    if bits == 0:
        raise QuantizationError(
            f"layer {where}: real value %{name} must cross onto a core but {num.name} carries "
            "binary spikes only; this group belongs on the host (profile.accepts_graded_input)"
        )
    if is_signed(stats, name):
        qmax = (1 << (bits - 1)) - 1
        return -qmax, qmax
    return 0, (1 << bits) - 1


def graded_shift(wmax: float, fold: float, num: IntNumerics) -> int:
    """j with input scale sigma 2^j: the graded synapse's largest weight lands on e = e_min.

    max|W| sigma 2^j / fold <= M 2^e_min sigma, the largest such j: full weight precision at
    the finest exponent, and the finest input grid that allows it (independent of sigma).
    """
    if wmax <= 0:
        return 0
    return _log2_floor(num.weight_max * 2.0 ** num.weight_exp_range[0] * fold / wmax)


def _check_member(node: Node) -> None:
    """Refuse a dendrite op without an exact integer form, naming it."""
    op = node.op
    if isinstance(op, BatchNorm):
        raise QuantizationError(
            f"layer {node.where()}: unfolded BatchNorm inside a core dendrite; fold it into "
            "the conv before quantizing (passes.fold_batchnorm: its conv must have no other "
            "reader)"
        )
    if isinstance(op, Affine) and not float(op.scale).is_integer():
        raise QuantizationError(
            f"layer {node.where()}: Affine scale {op.scale} has no integer form on cores; "
            "fold it into the preceding weights"
        )
    if isinstance(op, Pad) and op.value != 0.0:
        raise QuantizationError(f"layer {node.where()}: only zero padding runs on cores")
    if not isinstance(op, (SynapseOp, LIF, LIFMembrane, Heaviside, *INT_GLUE)):
        raise QuantizationError(
            f"layer {node.where()}: {op.type_name} has no integer kernel on cores"
        )


def _log2_floor(x: float) -> int:
    return math.floor(math.log2(x))


def _synapse_limits(
    graph: Graph, node: Node, base: float, fold: float, num: IntNumerics, stats: CalibrationStats
) -> dict[str, int]:
    """Weight and bias limits on n of one synapse op."""
    op = node.op
    assert isinstance(op, SynapseOp)
    refs = op.param_refs()
    x = node.inputs[0]
    out: dict[str, int] = {}
    wmax = float(torch.as_tensor(graph.param(refs["weight"])).double().abs().max()) / fold
    if graph.meta(x).kind == "spike":
        top = num.weight_max * 2.0 ** num.weight_exp_range[1] * base
        if wmax > 0:
            out[f"weights of {node.name}"] = _log2_floor(top / wmax)
    else:  # graded: input scale sigma 2^j; payloads max|x| / (sigma 2^j) must fit qmax
        _qmin, qmax = payload_range(stats, x, num, node.where())
        j = graded_shift(wmax * fold, fold, num)
        a = stat(stats, x)
        if a > 0:
            out[f"payload of {node.name}"] = _log2_floor(qmax * base * 2.0**j / a)
    if "bias" in refs:
        bmax = float(torch.as_tensor(graph.param(refs["bias"])).double().abs().max()) / fold
        m_hi = (1 << (num.bias_mantissa_bits - 1)) - 1
        room = m_hi * 2.0 ** ((1 << num.bias_exp_bits) - 1) * base
        if bmax > 0:
            out[f"bias of {node.name}"] = _log2_floor(room / bmax) - num.act_shift
    return out


def plan_group(
    graph: Graph, group: NeuronGroup, num: IntNumerics, stats: CalibrationStats, headroom: int
) -> GroupPlan:
    """The limits on n of one core group (module docstring)."""
    neuron = graph.node(group.name)
    op = neuron.op
    owned = {group.name, *group.owned}
    members = tuple(n.name for n in graph.nodes if n.name in owned)
    for name in members:
        _check_member(graph.node(name))
    a_x = stat(stats, neuron.inputs[0])
    limits: dict[str, int] = {}
    act = num.act_shift
    if isinstance(op, LIF):
        if op.v_reset != 0.0 or not op.v_threshold > 0:
            raise QuantizationError(
                f"layer {neuron.where()}: only hard reset to 0 with v_threshold > 0 maps onto the "
                f"integer LIF (got v_reset={op.v_reset}, v_threshold={op.v_threshold})"
            )
        base, fold = op.v_threshold, (op.tau if op.decay_input else 1.0)
        v0 = [stat(stats, graph.node(m).inputs[1]) for m in members if _has_v0(graph.node(m))]
        a_v = max([op.v_threshold, a_x if op.decay_input else op.tau * a_x, *v0])
        limits["threshold"] = num.threshold_mantissa_bits - 1 + num.threshold_shift - act
        n_min = num.threshold_shift - act
    else:
        assert isinstance(op, Heaviside)
        base, fold, a_v, n_min = (abs(op.threshold) or 1.0), 1.0, a_x, -N_CAP
        if op.threshold != 0.0:  # |threshold| / v_unit = 2^(n + a) as mantissa or as a bias
            limits["threshold"] = (
                num.threshold_mantissa_bits - 1 + num.threshold_shift - act
                if op.threshold > 0
                else num.bias_mantissa_bits - 2 + (1 << num.bias_exp_bits) - 1 - act
            )
    if a_v > 0:
        limits["voltage"] = _log2_floor(2.0 ** (num.voltage_bits - 1 - headroom - act) * base / a_v)
    if num.current_bits > 0 and a_x > 0:
        room = 2.0 ** (num.current_bits - 1 - headroom - act) * base * fold
        limits["current"] = _log2_floor(room / a_x)
    for name in members:
        node = graph.node(name)
        if isinstance(node.op, SynapseOp):
            limits.update(_synapse_limits(graph, node, base, fold, num, stats))
    return GroupPlan(group.name, neuron.where(), members, base, fold, n_min, limits, a_v)


def _has_v0(node: Node) -> bool:
    return isinstance(node.op, LIF | LIFMembrane) and len(node.inputs) == 2


def union_chains(graph: Graph, plans: Mapping[str, GroupPlan]) -> dict[str, str]:
    """Group -> chain root; LIF calls whose v0 is another core group's membrane share a root."""
    member_of = {m: name for name, plan in plans.items() for m in plan.members}
    parent = {name: name for name in plans}

    def root(x: str) -> str:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for name, plan in plans.items():
        for m in plan.members:
            node = graph.node(m)
            if not _has_v0(node):
                continue
            src = graph.get(node.inputs[1])
            if src is not None and isinstance(src.op, LIFMembrane) and src.name in member_of:
                parent[root(member_of[src.name])] = root(name)
    return {name: root(name) for name in plans}
