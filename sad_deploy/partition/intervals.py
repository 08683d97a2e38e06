"""Backward interval maps: which input elements an output interval of an op depends on.

Every tensor the partitioner reasons about is viewed as 4 axes (N, C, H, W): a 4-D tensor as
is, a 2-D (N, F) tensor as (N, F, 1, 1). A slice of neurons is a box, one interval [lo, hi) per
axis, and each op maps an output box to the input box it reads, axis by axis. The maps are
vectorised: ``lo`` and ``hi`` are int64 arrays (one entry per tile along that axis); an empty
interval has lo >= hi. The maps are supersets where an op reads fewer elements than its box
(bilinear corners), never subsets, so a capacity bound derived from them is safe.

One table (``BACKWARD``) keyed by op type; an op missing from it is not dendritic glue.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sad_deploy.ir import (
    Add,
    Affine,
    BatchNorm,
    Cast,
    Concat,
    Conv2d,
    Linear,
    Op,
    Pad,
    Slice,
    Sub,
    Upsample,
)

IntArray = np.ndarray
Interval = tuple[IntArray, IntArray]


def view4(shape: tuple[int, ...]) -> tuple[int, int, int, int] | None:
    """The (N, C, H, W) view of a per-step shape, or None for ranks other than 2 and 4."""
    if len(shape) == 4:
        n, c, h, w = shape
        return (n, c, h, w)
    if len(shape) == 2:
        return (shape[0], shape[1], 1, 1)
    return None


@dataclass(frozen=True, slots=True)
class AxisCtx:
    """What a backward map needs: the op, the axis, the input index and both 4-D views."""

    op: Op
    axis: int
    index: int
    in_view: tuple[int, int, int, int]
    out_view: tuple[int, int, int, int]
    rank: int = 4
    weight_shape: tuple[int, ...] = ()
    offset: int = 0


def _clip(lo: IntArray, hi: IntArray, size: int) -> Interval:
    lo2 = np.clip(lo, 0, size)
    hi2 = np.clip(hi, 0, size)
    return lo2, np.maximum(hi2, lo2)


def _empty_like(lo: IntArray, hi: IntArray) -> IntArray:
    return hi <= lo


def _elementwise(ctx: AxisCtx, lo: IntArray, hi: IntArray) -> Interval:
    size = ctx.in_view[ctx.axis]
    if size == 1 and ctx.out_view[ctx.axis] != 1:  # broadcast axis: element 0 serves all
        empty = _empty_like(lo, hi)
        return np.zeros_like(lo), np.where(empty, 0, 1)
    return lo.copy(), hi.copy()


def _pad(ctx: AxisCtx, lo: IntArray, hi: IntArray) -> Interval:
    op = ctx.op
    assert isinstance(op, Pad)
    before = op.widths[ctx.axis][0] if ctx.axis < ctx.rank else 0
    empty = _empty_like(lo, hi)
    lo2, hi2 = _clip(lo - before, hi - before, ctx.in_view[ctx.axis])
    return np.where(empty, 0, lo2), np.where(empty, 0, hi2)


def _slice(ctx: AxisCtx, lo: IntArray, hi: IntArray) -> Interval:
    op = ctx.op
    assert isinstance(op, Slice)
    if op.axis != ctx.axis:
        return lo.copy(), hi.copy()
    empty = _empty_like(lo, hi)
    first = op.start + lo * op.step
    last = op.start + (hi - 1) * op.step + 1
    return np.where(empty, 0, first), np.where(empty, 0, last)


def _concat(ctx: AxisCtx, lo: IntArray, hi: IntArray) -> Interval:
    op = ctx.op
    assert isinstance(op, Concat)
    if op.axis != ctx.axis:
        return lo.copy(), hi.copy()
    return _clip(lo - ctx.offset, hi - ctx.offset, ctx.in_view[ctx.axis])


def _upsample(ctx: AxisCtx, lo: IntArray, hi: IntArray) -> Interval:
    op = ctx.op
    assert isinstance(op, Upsample)
    if ctx.axis < 2:
        return lo.copy(), hi.copy()
    size_in, size_out = ctx.in_view[ctx.axis], ctx.out_view[ctx.axis]
    k = ctx.axis - 2
    ratio = 1.0 / op.scale[k] if op.scale is not None else size_in / size_out
    empty = _empty_like(lo, hi)
    if op.mode == "nearest":
        first = np.floor(lo * ratio).astype(np.int64)
        last = np.floor((hi - 1) * ratio).astype(np.int64) + 1
    elif op.align_corners:
        r = (size_in - 1) / (size_out - 1) if size_out > 1 else 0.0
        first = np.floor(lo * r).astype(np.int64)
        last = np.floor((hi - 1) * r).astype(np.int64) + 2
    else:
        first = np.floor(np.maximum((lo + 0.5) * ratio - 0.5, 0.0)).astype(np.int64)
        last = np.floor(np.maximum((hi - 0.5) * ratio - 0.5, 0.0)).astype(np.int64) + 2
    lo2, hi2 = _clip(first, last, size_in)
    return np.where(empty, 0, lo2), np.where(empty, 0, hi2)


def _conv2d(ctx: AxisCtx, lo: IntArray, hi: IntArray) -> Interval:
    op = ctx.op
    assert isinstance(op, Conv2d)
    empty = _empty_like(lo, hi)
    if ctx.axis == 0:
        return lo.copy(), hi.copy()
    if ctx.axis == 1:
        out_per_group = ctx.out_view[1] // op.groups
        in_per_group = ctx.in_view[1] // op.groups
        g_lo = lo // out_per_group
        g_hi = (np.maximum(hi, 1) - 1) // out_per_group + 1
        return np.where(empty, 0, g_lo * in_per_group), np.where(empty, 0, g_hi * in_per_group)
    k = ctx.axis - 2
    kernel = ctx.weight_shape[2 + k]
    stride, pad, dil = op.stride[k], op.padding[k], op.dilation[k]
    first = lo * stride - pad
    last = (hi - 1) * stride - pad + (kernel - 1) * dil + 1
    lo2, hi2 = _clip(first, last, ctx.in_view[ctx.axis])
    return np.where(empty, 0, lo2), np.where(empty, 0, hi2)


def _linear(ctx: AxisCtx, lo: IntArray, hi: IntArray) -> Interval:
    empty = _empty_like(lo, hi)
    if ctx.axis == 1:
        return np.zeros_like(lo), np.where(empty, 0, ctx.in_view[1])
    return lo.copy(), hi.copy()


BackwardFn = Callable[[AxisCtx, IntArray, IntArray], Interval]

#: op type -> backward interval map, for linear per-step glue (``passes.group_neurons.GLUE``,
#: the one list of glue ops; a test checks this table maps every one) and synapse ops.
BACKWARD: dict[type[Op], BackwardFn] = {
    BatchNorm: _elementwise,
    Affine: _elementwise,
    Cast: _elementwise,
    Add: _elementwise,
    Sub: _elementwise,
    Pad: _pad,
    Slice: _slice,
    Concat: _concat,
    Upsample: _upsample,
    Conv2d: _conv2d,
    Linear: _linear,
}


def glue_taps(op: Op) -> int:
    """Upper bound on how many input elements one output element of a glue op reads."""
    if isinstance(op, Upsample) and op.mode == "bilinear":
        return 4
    return 1


def taps_prefix(
    size_out: int, size_in: int, kernel: int, stride: int, pad: int, dil: int
) -> IntArray:
    """Prefix sums of valid kernel taps per output position along one conv axis.

    taps[o] = #{u in [0, kernel): 0 <= o * stride - pad + u * dil < size_in}; the result P has
    P[i] = sum_{o < i} taps[o], so an output interval [lo, hi) has P[hi] - P[lo] taps.
    """
    o = np.arange(size_out, dtype=np.int64)[:, None]
    u = np.arange(kernel, dtype=np.int64)[None, :]
    pos = o * stride - pad + u * dil
    taps = ((pos >= 0) & (pos < size_in)).sum(axis=1)
    return np.concatenate([[0], np.cumsum(taps)]).astype(np.int64)


def conv_distinct(
    lo: IntArray, hi: IntArray, size_in: int, kernel: int, stride: int, pad: int, dil: int
) -> IntArray:
    """Distinct valid input positions read by conv outputs [lo, hi) along one axis, per tile.

    {o * stride - pad + u * dil : lo <= o < hi, 0 <= u < kernel} inside [0, size_in); exact,
    unlike the interval hull (a dilated kernel skips most of its hull).
    """
    out = np.zeros(len(lo), dtype=np.int64)
    if len(lo) == 0:
        return out
    width = int(max(int((hi - lo).max(initial=0)), 0))
    if width == 0:
        return out
    o = lo[:, None] + np.arange(width, dtype=np.int64)[None, :]
    valid_o = o < hi[:, None]
    pos = (o * stride - pad)[:, :, None] + (np.arange(kernel, dtype=np.int64) * dil)[None, None, :]
    ok = valid_o[:, :, None] & (pos >= 0) & (pos < size_in)
    flat = np.where(ok, pos, -1).reshape(len(lo), -1)
    flat = np.sort(flat, axis=1)
    distinct = (flat[:, 1:] != flat[:, :-1]) & (flat[:, 1:] >= 0)
    out = distinct.sum(axis=1) + (flat[:, 0] >= 0)
    return out.astype(np.int64)


def ceil_div(a: int, b: int) -> int:
    """ceil(a / b) for positive ints."""
    return -(-a // b)


def lcm(a: int, b: int) -> int:
    """Least common multiple."""
    return a * b // math.gcd(a, b)
