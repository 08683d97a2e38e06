"""ONNX exporters of layout ops, time-axis ops and the host ops ONNX can express.

Held layout (T, *S): per-step axis ``a`` is ONNX axis ``a + 1``; the time ops work on axis 0.
BEVSplat is in ``onnx_splat`` and TrajectoryCost in ``onnx_cost``.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from sad_deploy.export.onnx_emit import ExportFn, OnnxEmitter, held_shape
from sad_deploy.ir.graph import Node
from sad_deploy.ir.ops import (
    ArgMax,
    Concat,
    ConcatT,
    Constant,
    EgoPoseChannels,
    Expand,
    OuterProduct,
    Pad,
    Permute,
    RepeatT,
    Reshape,
    Select,
    Slice,
    SliceT,
    Softmax,
    TemporalFusion,
    TimeFromAxis,
    TimeToAxis,
    TrajectorySelect,
)
from sad_deploy.ir.ops_base import Op
from sad_deploy.ir.tensor import TensorMeta

Ins = tuple[str, ...]
Metas = tuple[TensorMeta, ...]


def _reshape(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    return em.reshape(ins[0], held_shape(node.meta))


def _permute(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    assert isinstance(node.op, Permute)
    return em.emit("Transpose", [ins[0]], perm=[0, *(d + 1 for d in node.op.dims)])


def _expand(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    return em.emit("Expand", [ins[0], em.ints(held_shape(node.meta))])


def _slice(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    op = node.op
    assert isinstance(op, Slice)
    args = [em.ints([op.start]), em.ints([op.stop]), em.ints([op.axis + 1]), em.ints([op.step])]
    return em.emit("Slice", [ins[0], *args])


def _select(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    op = node.op
    assert isinstance(op, Select)
    index = em.const(np.array(op.index, np.int64), "index")
    return em.emit("Gather", [ins[0], index], axis=op.axis + 1)


def _concat(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    assert isinstance(node.op, Concat)
    return em.emit("Concat", list(ins), axis=node.op.axis + 1)


def _pad(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    op = node.op
    assert isinstance(op, Pad)
    pads = [0, *(w[0] for w in op.widths), 0, *(w[1] for w in op.widths)]
    value = em.scalar(op.value, metas[0].dtype)
    return em.emit("Pad", [ins[0], em.ints(pads), value], mode="constant")


def _constant(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    assert isinstance(node.op, Constant)
    return em.param(node.op.value, lambda a: a[None])


def _repeat_t(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    return em.emit("Expand", [ins[0], em.ints(held_shape(node.meta))])


def _concat_t(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    return em.emit("Concat", list(ins), axis=0)


def _slice_t(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    op = node.op
    assert isinstance(op, SliceT)
    return em.emit("Slice", [ins[0], em.ints([op.start]), em.ints([op.stop]), em.ints([0])])


def _time_from_axis(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    axis, ndim = node.op.axis, metas[0].ndim  # type: ignore[attr-defined]
    squeezed = em.emit("Squeeze", [ins[0], em.ints([0])])
    perm = [axis, *(d for d in range(ndim) if d != axis)]
    return em.emit("Transpose", [squeezed], perm=perm)


def _time_to_axis(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    axis, ndim = node.op.axis, metas[0].ndim  # type: ignore[attr-defined]
    perm = [*range(1, axis + 1), 0, *range(axis + 1, ndim + 1)]
    moved = em.emit("Transpose", [ins[0]], perm=perm)
    return em.emit("Unsqueeze", [moved, em.ints([0])])


def _softmax(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    assert isinstance(node.op, Softmax)
    return em.emit("Softmax", [ins[0]], axis=node.op.axis + 1)


def _argmax(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    assert isinstance(node.op, ArgMax)
    return em.emit("ArgMax", [ins[0]], axis=node.op.axis + 1, keepdims=0, select_last_index=0)


def _outer(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    assert isinstance(node.op, OuterProduct)
    axis = node.op.axis + 1
    a = em.emit("Unsqueeze", [ins[0], em.ints([axis + 1])])
    b = em.emit("Unsqueeze", [ins[1], em.ints([axis])])
    return em.emit("Mul", [a, b])


def _temporal_fusion(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    op, x = node.op, metas[0]
    assert isinstance(op, TemporalFusion)
    frames = x.shape[op.axis]
    if frames == 1:
        return ins[0]  # y_0 = x_0
    parts = em.emit_multi("Split", [ins[0], em.ints([1] * frames)], frames, axis=op.axis + 1)
    discount = em.scalar(op.discount, x.dtype)
    fused = [parts[0]]
    for part in parts[1:]:
        fused.append(em.emit("Add", [em.emit("Mul", [fused[-1], discount]), part]))
    return em.emit("Concat", fused, axis=op.axis + 1)


def _ego_pose(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    bev, ego = metas
    t, (b, s, _, x, y) = bev.steps, bev.shape
    zeros = em.const(np.zeros((t, b, 1, ego.shape[-1]), ego.dtype), "zeros")
    motion = ins[1]
    if s > 1:
        prev = em.emit("Slice", [ins[1], em.ints([0]), em.ints([s - 1]), em.ints([2])])
        motion = em.emit("Concat", [zeros, prev], axis=2)
    else:
        motion = zeros
    planes = em.emit("Unsqueeze", [motion, em.ints([4, 5])])
    planes = em.emit("Expand", [planes, em.ints([t, b, s, ego.shape[-1], x, y])])
    return em.emit("Concat", [ins[0], planes], axis=3)


def _trajectory_select(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    best = em.emit("ArgMin", [ins[1]], axis=2, keepdims=1, select_last_index=0)
    return em.emit("GatherND", [ins[0], best], batch_dims=2)


EXPORTERS: Mapping[type[Op], ExportFn] = {
    Reshape: _reshape,
    Permute: _permute,
    Expand: _expand,
    Slice: _slice,
    Select: _select,
    Concat: _concat,
    Pad: _pad,
    Constant: _constant,
    RepeatT: _repeat_t,
    ConcatT: _concat_t,
    SliceT: _slice_t,
    TimeFromAxis: _time_from_axis,
    TimeToAxis: _time_to_axis,
    Softmax: _softmax,
    ArgMax: _argmax,
    OuterProduct: _outer,
    TemporalFusion: _temporal_fusion,
    EgoPoseChannels: _ego_pose,
    TrajectorySelect: _trajectory_select,
}
