"""Counting from tensors: synaptic events, MACs, neuron updates, spikes and host FLOPs.

Synapse ops (``SynapseTable``): a synapse is a (weight != 0) connection. For every input
element the table holds its *fan-out*, the number of synapses it reaches, exact at padded
borders, strides, dilation and groups (``conv_fanout``: the transposed conv of an all-ones
output with 1[w != 0], computed separably; for a linear, the non-zero weights of its
column). Per step:

    events    = sum_{n, i} 1[x[t, n, i] != 0] * fanout[i]        (each (input, synapse) once)
    spike input:  ac = events
    real input:   mac_dense = out_numel * fan_in (C/groups * kh * kw, or in_features),
                  mac_effective = events

Neuron ops, per step: ``neuron_updates_active`` = neurons whose input is non-zero (bias
included) or that spiked; the rest are inactive; ``spikes`` = neurons that fired.

Host FLOPs (``HOST_FLOPS``, per op type, per step): documented estimates of the arithmetic a
CPU does, one per multiply-accumulate or other operation; layout ops move data and cost 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

import torch
import torch.nn.functional as F

from sad_deploy.counts import OpCounts
from sad_deploy.ir import (
    AdaptiveAvgPool2d,
    Add,
    Affine,
    ArgMax,
    AvgPool2d,
    BatchNorm,
    BEVSplat,
    Blend,
    Clamp,
    Conv2d,
    Div,
    EgoPoseChannels,
    Exp,
    Graph,
    Linear,
    Maximum,
    MaxPool2d,
    MeanT,
    Mul,
    Node,
    Op,
    OuterProduct,
    Softmax,
    Sub,
    TemporalFusion,
    TrajectoryCost,
    TrajectorySelect,
    Upsample,
)


@dataclass(frozen=True, slots=True, eq=False)
class SynapseTable:
    """Connectivity of one synapse op: per-input-element fan-out and the dense fan-in."""

    fanout: torch.Tensor
    """int64, (C, H, W) for a conv, (F,) for a linear: synapses each input element reaches."""
    fan_in: int
    out_numel: int
    """Output elements per step (batch included)."""


def _taps(
    size_in: int, size_out: int, kernel: int, stride: int, pad: int, dil: int
) -> torch.Tensor:
    """A[u, p] = 1 when input position p meets kernel tap u of some output along one axis."""
    pos = torch.arange(size_out)[None, :] * stride - pad + torch.arange(kernel)[:, None] * dil
    hits = torch.zeros(kernel, size_in, dtype=torch.float64)
    for u in range(kernel):
        ok = pos[u][(pos[u] >= 0) & (pos[u] < size_in)]
        hits[u, ok] = 1.0  # each (output, tap) reads one input position: no double hits
    return hits


def conv_fanout(op: Conv2d, weight: torch.Tensor, in_shape: tuple[int, ...]) -> torch.Tensor:
    """Synapses reached by each input element (C, H, W) of a conv (weights != 0 only).

    fanout[c, h, w] = sum_{u, v} M[c, u, v] * A_h[u, h] * A_w[v, w], with M[c, u, v] the
    non-zero weights of input channel c at tap (u, v) over its group's outputs and A the tap
    hits along each axis (``_taps``); separable, so cheap even for the largest layers.
    """
    _, c, h, w = in_shape
    o_ch, c_g, kh, kw = weight.shape
    ho = (h + 2 * op.padding[0] - op.dilation[0] * (kh - 1) - 1) // op.stride[0] + 1
    wo = (w + 2 * op.padding[1] - op.dilation[1] * (kw - 1) - 1) // op.stride[1] + 1
    nz = (weight != 0).reshape(op.groups, o_ch // op.groups, c_g, kh, kw)
    m = nz.sum(dim=1, dtype=torch.float64).reshape(c, kh, kw)  # group-major channels
    a_h = _taps(h, ho, kh, op.stride[0], op.padding[0], op.dilation[0])
    a_w = _taps(w, wo, kw, op.stride[1], op.padding[1], op.dilation[1])
    return torch.einsum("cuv,uh,vw->chw", m, a_h, a_w).round().to(torch.int64)


def synapse_table(graph: Graph, node: Node, params: Mapping[str, torch.Tensor]) -> SynapseTable:
    """The connectivity table of a Conv2d or Linear node."""
    op = node.op
    in_shape = graph.meta(node.inputs[0]).shape
    if isinstance(op, Conv2d):
        weight = params[op.weight]
        fanout = conv_fanout(op, weight, in_shape)
        fan_in = int(weight.shape[1] * weight.shape[2] * weight.shape[3])
    else:
        assert isinstance(op, Linear)
        weight = params[op.weight]
        fanout = (weight != 0).sum(dim=0).to(torch.int64)
        fan_in = int(weight.shape[1])
    return SynapseTable(fanout, fan_in, node.meta.numel)


def synapse_step_counts(table: SynapseTable, x: torch.Tensor, spike_input: bool) -> list[OpCounts]:
    """Counts of every step of a synapse op on held input x (T, ...).

    One step at a time: the temporaries (a bool mask of the step, per-position sums) stay
    small next to the layer's own tensors.
    """
    out = []
    dense = table.out_numel * table.fan_in
    for t in range(x.shape[0]):
        nz = x[t] != 0
        if table.fanout.ndim == 3:
            per = nz.sum(dim=0, dtype=torch.int64)  # (C, H, W): batch summed
        else:
            per = nz.reshape(-1, table.fanout.shape[0]).sum(dim=0, dtype=torch.int64)
        events = int((per * table.fanout).sum())
        if spike_input:
            out.append(OpCounts(ac=events))
        else:
            out.append(OpCounts(mac_dense=dense, mac_effective=events))
    return out


def events_per_output(op: Op, params: Mapping[str, torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    """(input != 0, synapse) pairs reaching each output element, every step of held x (T, ...).

    One conv (or matmul) of the binarised input with the binarised weights, in float32:
    every count is at most the fan-in (< 2**24), so the sums are exact in any order.
    """
    nz = (x != 0).to(torch.float32)
    if isinstance(op, Conv2d):
        mask = (params[op.weight] != 0).to(torch.float32)
        out = F.conv2d(nz.flatten(0, 1), mask, None, op.stride, op.padding, op.dilation,
                       op.groups)  # fmt: skip
        return out.reshape(*x.shape[:2], *out.shape[1:])
    assert isinstance(op, Linear)
    return F.linear(nz, (params[op.weight] != 0).to(torch.float32))


# ---- host FLOPs per op type --------------------------------------------------------------------

FlopFn = Callable[[Graph, Node], int]


def _per_out(k: int) -> FlopFn:
    return lambda g, n: k * n.meta.numel


def _per_in(k: int) -> FlopFn:
    return lambda g, n: k * g.meta(n.inputs[0]).numel


def _window(g: Graph, n: Node) -> int:
    op = n.op
    assert isinstance(op, AvgPool2d | MaxPool2d)
    return n.meta.numel * op.kernel_size[0] * op.kernel_size[1]


def _upsample(g: Graph, n: Node) -> int:
    op = n.op
    assert isinstance(op, Upsample)
    return 7 * n.meta.numel if op.mode == "bilinear" else 0  # 3 lerps of (sub, mul, add) + 1


def _mean_t(g: Graph, n: Node) -> int:
    return g.meta(n.inputs[0]).total_numel  # one add (or the final scale) per input value


def _bev_splat(g: Graph, n: Node) -> int:
    """Per frustum point: ~30 ops of geometry (K^-1, R, t, voxel index) + C adds of the splat."""
    feats = g.meta(n.inputs[0]).shape  # (B*S*N, C, D, H, W)
    points = feats[0] * math.prod(feats[2:])
    return points * (feats[1] + 30)


def _trajectory_cost(g: Graph, n: Node) -> int:
    """Per (candidate, future step): 5 cost maps sampled over the ego footprint + 20 scalar ops."""
    op = n.op
    assert isinstance(op, TrajectoryCost)
    b, m, t, _ = g.meta(n.inputs[0]).shape
    cells = math.ceil(op.ego_length / op.x_bound[2]) * math.ceil(op.ego_width / op.y_bound[2])
    return b * m * t * (5 * 2 * cells + 20)


#: Op type -> FLOPs of one step when the op runs on the host (absent types: 0).
HOST_FLOPS: Mapping[type[Op], FlopFn] = MappingProxyType(
    {
        Softmax: _per_in(5),  # max, subtract, exp, sum, divide
        ArgMax: _per_in(1),
        OuterProduct: _per_out(1),
        BEVSplat: _bev_splat,
        TemporalFusion: _per_out(2),
        EgoPoseChannels: lambda g, n: 0,
        TrajectoryCost: _trajectory_cost,
        TrajectorySelect: lambda g, n: math.prod(g.meta(n.inputs[1]).shape),
        Add: _per_out(1),
        Sub: _per_out(1),
        Mul: _per_out(1),
        Div: _per_out(1),
        Maximum: _per_out(1),
        Exp: _per_out(1),
        Affine: _per_out(2),
        Clamp: _per_out(2),
        Blend: _per_out(3),
        BatchNorm: _per_out(2),  # folded scale and shift
        AvgPool2d: _window,
        MaxPool2d: _window,
        AdaptiveAvgPool2d: _per_in(1),
        Upsample: _upsample,
        MeanT: _mean_t,
    }
)


def host_flops(graph: Graph, node: Node) -> int:
    """FLOPs of one step of ``node`` on the host (``MeanT``: of its whole run)."""
    fn = HOST_FLOPS.get(type(node.op))
    return 0 if fn is None else int(fn(graph, node))


def value_bytes(meta_dtype_size: int, x_t: torch.Tensor, spike: bool) -> int:
    """Bytes to move one step of a value across the host boundary.

    Spikes travel as address events (4 bytes per spike); real values as dense arrays.
    """
    if spike:
        return 4 * int((x_t != 0).sum())
    return meta_dtype_size * x_t.numel()
