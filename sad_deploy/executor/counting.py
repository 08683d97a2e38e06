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
    EgoMotionPrior,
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
    """Connectivity of one synapse op in factors small next to its input, and the fan-in.

    A conv's fan-out is kept factored (materialised it is an int64 per input element, GBs
    over the official graph): events = sum_{c, u, v} taps[c, u, v] * R[c, u, v], with
    R[c, u, v] = sum_{h, w} rows[u, h] * cols[v, w] * (non-zero inputs at c, h, w).
    """

    taps: torch.Tensor
    """int64: a conv's M[c, u, v] (``conv_fanout``); a linear's fan-out per feature (F,)."""
    rows: torch.Tensor | None
    """A conv's tap hits along H, A_h[u, h] in {0, 1} (float32); None for a linear."""
    cols: torch.Tensor | None
    """A conv's tap hits along W, A_w[v, w]."""
    fan_in: int
    out_numel: int
    """Output elements per step (batch included)."""
    in_shape: tuple[int, ...]
    """Per-sample input shape: (C, H, W) or (F,)."""

    @property
    def fanout(self) -> torch.Tensor:
        """Synapses each input element reaches, int64 (C, H, W) or (F,)."""
        if self.rows is None or self.cols is None:
            return self.taps
        a_h, a_w = self.rows.to(torch.int64), self.cols.to(torch.int64)
        return torch.einsum("cuv,uh,vw->chw", self.taps, a_h, a_w)


def _taps(
    size_in: int, size_out: int, kernel: int, stride: int, pad: int, dil: int
) -> torch.Tensor:
    """A[u, p] = 1 when input position p meets kernel tap u of some output along one axis."""
    pos = torch.arange(size_out)[None, :] * stride - pad + torch.arange(kernel)[:, None] * dil
    hits = torch.zeros(kernel, size_in, dtype=torch.float32)
    for u in range(kernel):
        ok = pos[u][(pos[u] >= 0) & (pos[u] < size_in)]
        hits[u, ok] = 1.0  # each (output, tap) reads one input position: no double hits
    return hits


def conv_table(
    op: Conv2d, weight: torch.Tensor, in_shape: tuple[int, ...], out_numel: int
) -> SynapseTable:
    """The factored connectivity of a conv on inputs of ``in_shape`` (N, C, H, W)."""
    _, c, h, w = in_shape
    o_ch, c_g, kh, kw = weight.shape
    ho = (h + 2 * op.padding[0] - op.dilation[0] * (kh - 1) - 1) // op.stride[0] + 1
    wo = (w + 2 * op.padding[1] - op.dilation[1] * (kw - 1) - 1) // op.stride[1] + 1
    nz = (weight != 0).reshape(op.groups, o_ch // op.groups, c_g, kh, kw)
    m = nz.sum(dim=1, dtype=torch.int64).reshape(c, kh, kw)  # group-major channels
    a_h = _taps(h, ho, kh, op.stride[0], op.padding[0], op.dilation[0])
    a_w = _taps(w, wo, kw, op.stride[1], op.padding[1], op.dilation[1])
    return SynapseTable(m, a_h, a_w, c_g * kh * kw, out_numel, (c, h, w))


def conv_fanout(op: Conv2d, weight: torch.Tensor, in_shape: tuple[int, ...]) -> torch.Tensor:
    """Synapses reached by each input element (C, H, W) of a conv (weights != 0 only).

    fanout[c, h, w] = sum_{u, v} M[c, u, v] * A_h[u, h] * A_w[v, w], with M[c, u, v] the
    non-zero weights of input channel c at tap (u, v) over its group's outputs and A the tap
    hits along each axis (``_taps``): exact at padded borders, strides and dilation.
    """
    return conv_table(op, weight, in_shape, 0).fanout


def synapse_table(graph: Graph, node: Node, params: Mapping[str, torch.Tensor]) -> SynapseTable:
    """The connectivity table of a Conv2d or Linear node."""
    op = node.op
    in_shape = graph.meta(node.inputs[0]).shape
    if isinstance(op, Conv2d):
        return conv_table(op, params[op.weight], in_shape, node.meta.numel)
    assert isinstance(op, Linear)
    weight = params[op.weight]
    fanout = (weight != 0).sum(dim=0).to(torch.int64)
    return SynapseTable(fanout, None, None, int(weight.shape[1]), node.meta.numel,
                        (fanout.numel(),))  # fmt: skip


def input_counts(
    x_t: torch.Tensor, shape: tuple[int, ...], binary: bool, bound: int
) -> torch.Tensor:
    """Non-zero entries of one step at each input position (``shape``), batch summed, as floats.

    Exact: the counts are integers, held in float32 while ``bound`` (the largest partial sum
    the caller forms from them) is below 2**24, else float64. ``binary`` values are 0 or 1
    (spike tensors: the IR's ``spike`` kind), so their sum is the count, with no mask pass; any
    other tensor is masked by ``bool()`` (one cheap pass) and its bytes summed as integers.
    """
    rows = x_t.reshape(-1, math.prod(shape))
    dtype = torch.float32 if bound < 2**24 else torch.float64
    if binary and rows.is_floating_point():
        per = rows[0] if rows.shape[0] == 1 else rows.sum(dim=0, dtype=dtype)
    else:
        mask = rows.bool().view(torch.uint8)
        per = mask.sum(dim=0, dtype=torch.uint8 if rows.shape[0] < 256 else torch.int64)
    return per.to(dtype).view(shape)


def synapse_step_events(table: SynapseTable, x_t: torch.Tensor, binary: bool) -> int:
    """Synaptic events of one step: sum over non-zero inputs of their fan-out, exactly.

    For a conv, R = A_h @ counts @ A_w^T by two matrix products of 0/1 matrices with the
    integer counts: every partial sum is an integer of at most batch * H * W, exact in the
    dtype ``input_counts`` picks, in any summation order. ``binary``: see ``input_counts``.
    """
    batch = x_t.numel() // math.prod(table.in_shape)
    if table.rows is None or table.cols is None:
        per = input_counts(x_t, table.in_shape, binary, batch)
        return int((per.to(torch.int64) * table.taps).sum())
    _, h, w = table.in_shape
    per = input_counts(x_t, table.in_shape, binary, batch * h * w)
    by_row = table.rows.to(per.dtype) @ per  # (kh, H) @ (C, H, W) -> (C, kh, W)
    reach = by_row @ table.cols.to(per.dtype).T  # (C, kh, kw)
    return int((reach.to(torch.int64) * table.taps).sum())


def synapse_step_counts(table: SynapseTable, x: torch.Tensor, spike_input: bool) -> list[OpCounts]:
    """Counts of every step of a synapse op on held input x (T, ...).

    One step at a time: the temporaries (per-position counts of the step) stay small next to
    the layer's own tensors.
    """
    out = []
    dense = table.out_numel * table.fan_in
    for t in range(x.shape[0]):
        events = synapse_step_events(table, x[t], binary=spike_input)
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


def _ego_motion_prior(g: Graph, n: Node) -> int:
    """Per (candidate, future step): 2 subtractions, 2 squares, an add, a sqrt and the sum."""
    b, m, t, _ = g.meta(n.inputs[0]).shape
    return b * m * t * 7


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
        EgoMotionPrior: _ego_motion_prior,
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


def binary_count(x: torch.Tensor) -> int:
    """Ones in a tensor of 0.0 / 1.0 (spikes), exactly and fast: float32 sums of rows shorter
    than 2**24 are exact, and so is their float64 total."""
    inner = 1
    for size in reversed(x.shape):
        if inner >= 4096:
            break
        inner *= size
    if inner >= 2**24 or not x.is_floating_point():
        return int(torch.count_nonzero(x))
    return int(x.reshape(-1, inner).sum(dim=1).sum(dtype=torch.float64))


def value_bytes(meta_dtype_size: int, x_t: torch.Tensor, spike: bool) -> int:
    """Bytes to move one step of a value across the host boundary.

    Spikes travel as address events (4 bytes per spike); real values as dense arrays.
    """
    if spike:
        return 4 * int(torch.count_nonzero(x_t))
    return meta_dtype_size * x_t.numel()
