"""``quantize_graph``: a float IR graph -> `QuantizedGraph` for one hardware profile.

Preconditions: the graph verifies; BatchNorms sit right after the conv they scale (the pass runs
``passes.fold_batchnorm`` itself and refuses a BatchNorm left inside a core dendrite: quantizing
unfolded BN makes no sense, the chip has no BN unit). Float numerics return the input graph
unchanged.

Per core neuron group G (placement rule: ``graph_calib.split_groups``) one weight scale
sigma_G = base * 2^-n (base = v_threshold for LIF, |threshold| or 1 for Heaviside) and one
membrane LSB v_unit = sigma_G / 2^act_shift. Every synapse of G quantizes W * input_scale / fold
(fold = tau: the LIF's 1/tau input scale is folded into the weights, du = 2^decay_bits, dv =
2^decay_bits / tau) at sigma_G with the smallest non-clipping exponent(s) (minimum rounding
error, `quant.weights`). n is the largest value that every constraint allows (finer = less
rounding): threshold mantissa width, voltage and current widths against the calibrated max |X|
with ``headroom_bits`` to spare, every weight fitting at the top exponent, every bias fitting
mantissa << exponent. LIF calls chained through their membranes share one n, so membranes pass
between them as integers.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch

from sad_deploy.errors import QuantizationError
from sad_deploy.hwprofile import HardwareProfile
from sad_deploy.ir import LIF, Graph, Heaviside, LIFMembrane, Node, SynapseOp, verify
from sad_deploy.ir.tensor import Array
from sad_deploy.partition import NeuronGroup
from sad_deploy.passes import fold_batchnorm
from sad_deploy.quant.graph_calib import as_int_param, calibrate_graph, split_groups
from sad_deploy.quant.group_plan import (
    GroupPlan,
    graded_shift,
    payload_range,
    plan_group,
    union_chains,
)
from sad_deploy.quant.lif import lif_params_to_int
from sad_deploy.quant.numerics import FloatNumerics, IntNumerics, Numerics
from sad_deploy.quant.profile_numerics import numerics_from_profile
from sad_deploy.quant.qspec import (
    CalibrationStats,
    Conversion,
    GlueSpec,
    GroupSpec,
    NeuronSpec,
    NodeSpec,
    QuantizedGraph,
    SynapseSpec,
)
from sad_deploy.quant.weights import quantize_bias, quantize_weights

Calibration = CalibrationStats | Sequence[Mapping[str, Array]]


@dataclass(frozen=True, slots=True)
class QuantOptions:
    """Knobs of `quantize_graph`.

    weight_bits: use fewer weight bits than the profile's maximum (None: the maximum).
    per_channel: per-output-channel exponents (None: the profile's per_channel_scales).
    max_rel_error: refuse a layer whose relative L2 weight error exceeds this (None: never).
    headroom_bits: spare bits kept above the calibrated max |v| and |u|.
    """

    weight_bits: int | None = None
    per_channel: bool | None = None
    max_rel_error: float | None = 0.5
    headroom_bits: int = 1


def _numerics(profile: HardwareProfile, options: QuantOptions) -> Numerics:
    num = numerics_from_profile(profile)
    if options.weight_bits is None or isinstance(num, FloatNumerics):
        return num
    if not 2 <= options.weight_bits <= num.weight_bits:
        raise QuantizationError(
            f"weight_bits={options.weight_bits} is outside [2, {num.weight_bits}] on "
            f"{profile.name}; pick a width the profile's weight format allows"
        )
    return dataclasses.replace(num, weight_bits=options.weight_bits)


def quantize_graph(
    graph: Graph,
    profile: HardwareProfile,
    calibration: Calibration,
    options: QuantOptions | None = None,
) -> QuantizedGraph:
    """Quantize ``graph`` to ``profile``'s numerics (see the module docstring).

    ``calibration``: `CalibrationStats` from `calibrate_graph`, or a few input dicts to
    calibrate on. Raises QuantizationError naming the layer when a weight, bias, threshold or
    state cannot be represented (e.g. too few weight bits for a layer's dynamic range).
    """
    opts = options or QuantOptions()
    numerics = _numerics(profile, opts)
    if not isinstance(numerics, IntNumerics):
        return QuantizedGraph(graph, numerics, profile.name, {}, {}, {})
    folded = fold_batchnorm(graph)
    verify(folded)
    if isinstance(calibration, CalibrationStats):
        stats = calibration
    else:
        stats = calibrate_graph(folded, calibration)
    core, host, _owners = split_groups(folded, profile)
    plans = {g.name: plan_group(folded, g, numerics, stats, opts.headroom_bits) for g in core}
    n_of = _chain_exponents(folded, plans)
    specs: dict[str, NodeSpec] = {}
    groups: dict[str, GroupSpec] = {}
    conversions: dict[tuple[str, int], Conversion] = {}
    params: dict[str, Array | None] = {}
    replace: dict[str, list[Node]] = {}
    for group in core:
        plan = plans[group.name]
        built = _build_group(folded, group, plan, n_of[group.name], numerics, stats, opts)
        groups[group.name] = built.group
        specs.update(built.specs)
        conversions.update(built.conversions)
        params.update(built.params)
        replace.update(built.replace)
    from sad_deploy.ir.builder import rewrite
    from sad_deploy.passes.edit import unused_params

    out = rewrite(folded, replace=replace, params=params)
    old = [p for n in replace for p in folded.node(n).op.param_names()]
    out = rewrite(out, params=unused_params(out, old))
    verify(out)
    notes = tuple(
        f"{numerics.name}: {f} unknown in the profile, Lava's value assumed"
        for f in numerics.assumed
    )
    return QuantizedGraph(out, numerics, profile.name, specs, groups, conversions, host, notes)


def _chain_exponents(graph: Graph, plans: Mapping[str, GroupPlan]) -> dict[str, int]:
    """n per group: the minimum allowed over each chain of membrane-linked LIF calls."""
    chains = union_chains(graph, plans)
    best: dict[str, int] = {}
    for name, root in chains.items():
        best[root] = min(best.get(root, plans[name].n_max), plans[name].n_max)
    n_of = {name: best[root] for name, root in chains.items()}
    for name, n in n_of.items():
        plan = plans[name]
        if n < plan.n_min:
            why = ", ".join(f"{k} needs n <= {v}" for k, v in sorted(plan.limits.items()))
            raise QuantizationError(
                f"layer {plan.where}: no weight scale fits ({why}; n must be >= {plan.n_min}); "
                "use more weight or state bits, or a profile with a wider exponent range"
            )
    return n_of


@dataclass(frozen=True, slots=True)
class _Built:
    group: GroupSpec
    specs: dict[str, NodeSpec]
    conversions: dict[tuple[str, int], Conversion]
    params: dict[str, Array | None]
    replace: dict[str, list[Node]]


def _build_group(
    graph: Graph,
    group: NeuronGroup,
    plan: GroupPlan,
    n: int,
    num: IntNumerics,
    stats: CalibrationStats,
    opts: QuantOptions,
) -> _Built:
    """Specs, conversions and integer params of one core group at exponent ``n``."""
    sigma = plan.base * 2.0**-n
    unit = sigma / (1 << num.act_shift)
    members = set(plan.members)
    specs: dict[str, NodeSpec] = {}
    conversions: dict[tuple[str, int], Conversion] = {}
    params: dict[str, Array | None] = {}
    replace: dict[str, list[Node]] = {}
    for name in plan.members:
        node = graph.node(name)
        for i, src in enumerate(node.inputs):
            if src not in members:
                conversions[(name, i)] = _conversion(graph, node, i, plan, unit, num, stats)
        if isinstance(node.op, SynapseOp):
            spec, new_params, new_node = _synapse(graph, node, plan, sigma, unit, num, stats, opts)
            specs[name], replace[name] = spec, [new_node]
            params.update(new_params)
        elif isinstance(node.op, LIF | LIFMembrane | Heaviside):
            specs[name] = _neuron(node, plan, sigma, unit, num)
        else:
            specs[name] = _glue(node, plan, unit)
    needed = math.ceil(math.log2(plan.v_absmax / unit + 1)) + 1 if plan.v_absmax > 0 else 1
    gspec = GroupSpec(group.name, plan.members, unit, sigma, plan.fold, n, needed)
    return _Built(gspec, specs, conversions, params, replace)


def _conversion(
    graph: Graph,
    node: Node,
    index: int,
    plan: GroupPlan,
    unit: float,
    num: IntNumerics,
    stats: CalibrationStats,
) -> Conversion:
    """How input ``index`` of core node ``node`` enters the group (qspec module docstring)."""
    src = node.inputs[index]
    spike = graph.meta(src).kind == "spike"
    vmax = (1 << (num.voltage_bits - 1)) - 1
    if isinstance(node.op, LIF | LIFMembrane) and index == 1:
        return Conversion(unit, -vmax - 1, vmax, 1, "membrane")
    if isinstance(node.op, SynapseOp):
        if spike:
            return Conversion(1.0, 0, 1, 1, "spike")
        qmin, qmax = payload_range(stats, src, num, node.where())
        return Conversion(_graded_input_scale(graph, node, plan, unit, num), qmin, qmax, 1, "real")
    step = plan.fold * unit  # real value of one dendrite LSB
    if spike:
        k = round(1.0 / step)
        if k < 1:
            raise QuantizationError(
                f"layer {node.where()}: a spike added straight into the dendrite is worth "
                f"{1.0 / step:.3g} LSBs, below 1; the layer's scale is too coarse"
            )
        return Conversion(1.0, 0, 1, k, "spike")
    qmin, qmax = payload_range(stats, src, num, node.where())
    a = float(stats.absmax.get(src, 0.0))
    shift = max(0, math.ceil(math.log2(a / qmax / step))) if a > 0 else 0
    return Conversion(step * 2.0**shift, qmin, qmax, 1 << shift, "real")


def _graded_input_scale(
    graph: Graph, node: Node, plan: GroupPlan, unit: float, num: IntNumerics
) -> float:
    """sigma 2^j: the payload LSB of a graded synapse input (group_plan.graded_shift)."""
    op = node.op
    assert isinstance(op, SynapseOp)
    wmax = float(torch.as_tensor(graph.param(op.param_refs()["weight"])).double().abs().max())
    sigma = unit * (1 << num.act_shift)
    return sigma * 2.0 ** graded_shift(wmax, plan.fold, num)


def _synapse(
    graph: Graph,
    node: Node,
    plan: GroupPlan,
    sigma: float,
    unit: float,
    num: IntNumerics,
    stats: CalibrationStats,
    opts: QuantOptions,
) -> tuple[SynapseSpec, dict[str, Array | None], Node]:
    """Integer weights and bias of one core synapse op."""
    op = node.op
    assert isinstance(op, SynapseOp)
    refs = op.param_refs()
    w = torch.as_tensor(graph.param(refs["weight"])).double()
    x = node.inputs[0]
    spike = graph.meta(x).kind == "spike"
    s_in = 1.0 if spike else _graded_input_scale(graph, node, plan, unit, num)
    qt = quantize_weights(
        w * (s_in / plan.fold),
        num,
        node.name,
        scale=sigma,
        per_channel=opts.per_channel,
        max_rel_error=opts.max_rel_error,
    )
    w_name = f"{node.name}.qweight"
    new: dict[str, Array | None] = {w_name: as_int_param(qt.values, num.weight_bits)}
    b_name, b_err = None, None
    if "bias" in refs:
        b = torch.as_tensor(graph.param(refs["bias"])).double() / plan.fold
        qb = quantize_bias(b, num, node.name, unit=unit)
        b_name, b_err = f"{node.name}.qbias", qb.stats
        new[b_name] = qb.values.long()
    exps = tuple(int(e) for e in qt.exponents.reshape(-1).tolist())
    spec = SynapseSpec(
        node.name, plan.name, w_name, b_name, exps, sigma,
        "spike" if spike else "graded", s_in, num.weight_bits, qt.stats, b_err,
    )  # fmt: skip
    new_op = dataclasses.replace(op, weight=w_name, bias=b_name)  # type: ignore[type-var]
    return spec, new, dataclasses.replace(node, op=new_op)  # keeps its neuron group


def _neuron(node: Node, plan: GroupPlan, sigma: float, unit: float, num: IntNumerics) -> NeuronSpec:
    """Integer constants of a core neuron node."""
    op = node.op
    kind = type(op).__name__
    if isinstance(op, LIF | LIFMembrane):
        p = lif_params_to_int(op.tau, op.v_threshold, sigma, num, node.where())
        return NeuronSpec(
            node.name, plan.name, kind, op.tau, op.v_threshold, p.du, p.dv,  # type: ignore[arg-type]
            p.vth_mantissa, p.v_th_int, p.v_unit, plan.fold, p.threshold_error, p.tau_error,
        )  # fmt: skip
    assert isinstance(op, Heaviside)
    mant, v_th = _heaviside_register(op.threshold / unit, num, node.where())
    err = v_th * unit - op.threshold
    return NeuronSpec(
        node.name, plan.name, "Heaviside", 1.0, op.threshold, num.decay_unity,
        num.decay_unity, mant, v_th, unit, 1.0, err, 0.0,
    )  # fmt: skip


def _glue(node: Node, plan: GroupPlan, unit: float) -> GlueSpec:
    """Integer form of a dendrite glue op (validated in group_plan)."""
    offset = float(getattr(node.op, "offset", 0.0))
    return GlueSpec(node.name, plan.name, round(offset / (plan.fold * unit)))


def _heaviside_register(target: float, num: IntNumerics, where: str) -> tuple[int, int]:
    """(mantissa, v_th_int) of a Heaviside: it fires iff u >= ceil(target), ties included.

    A Heaviside holds no state, so a constant compartment bias b is a pure threshold offset:
    the comparator fires at u + b > m << shift (strict) or u + b >= m << shift, so v_th_int =
    (m << shift) + strict - b for the smallest m >= 0 with b >= 0. Threshold 0 on a strict
    chip is m = 0, b = 1: fire iff u >= 0, as the float 1[x >= 0] on every grid point.
    """
    v_th = math.ceil(target)
    strict = int(num.threshold_compare == "gt")
    mant = max(0, -(-(v_th - strict) // (1 << num.threshold_shift)))
    bias = (mant << num.threshold_shift) + strict - v_th
    bias_max = ((1 << (num.bias_mantissa_bits - 1)) - 1) << ((1 << num.bias_exp_bits) - 1)
    if mant >= 1 << num.threshold_mantissa_bits or bias > bias_max:
        raise QuantizationError(
            f"layer {where}: Heaviside threshold of {target:.6g} LSBs needs mantissa {mant} and "
            f"bias {bias} on {num.name}; the layer's scale does not fit its threshold"
        )
    return mant, v_th
