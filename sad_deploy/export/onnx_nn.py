"""ONNX exporters of synapse, neuron, elementwise and pool ops (held layout (T, *S)).

LIF is unrolled over its T steps with the interpreter's operand order (``kernels.neuron``):

    decay_input:      H_t = V_{t-1} + (X_t - (V_{t-1} - v_reset)) / tau
    not decay_input:  H_t = V_{t-1} - (V_{t-1} - v_reset) / tau + X_t
    S_t = Cast(GreaterOrEqual(H_t - v_threshold, 0))
    hard reset:       V_t = H_t * (1 - S_t) (+ v_reset * S_t when v_reset != 0)
    soft reset:       V_t = H_t - v_threshold * S_t

with H_1 = X_1 / tau when there is no v0 and v_reset is 0 (the model's first step).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from sad_deploy.errors import ExportError
from sad_deploy.export.onnx_emit import ExportFn, OnnxEmitter, onnx_dtype
from sad_deploy.ir.graph import Node
from sad_deploy.ir.ops import (
    LIF,
    AdaptiveAvgPool2d,
    Add,
    Affine,
    AvgPool2d,
    BatchNorm,
    Blend,
    Cast,
    Clamp,
    Conv2d,
    Div,
    Exp,
    Heaviside,
    LIFMembrane,
    Linear,
    Maximum,
    MaxPool2d,
    MeanT,
    Mul,
    Sub,
    Upsample,
)
from sad_deploy.ir.ops_base import Op
from sad_deploy.ir.tensor import TensorMeta, to_numpy

Ins = tuple[str, ...]
Metas = tuple[TensorMeta, ...]


def _conv2d(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    op = node.op
    assert isinstance(op, Conv2d)
    args = [em.param(op.weight)] + ([em.param(op.bias)] if op.bias else [])
    (ph, pw), kh_kw = op.padding, em.graph.param(op.weight).shape[2:]
    return em.per_step(
        ins[0],
        metas[0],
        node.meta,
        lambda x: em.emit(
            "Conv",
            [x, *args],
            kernel_shape=[int(k) for k in kh_kw],
            strides=list(op.stride),
            pads=[ph, pw, ph, pw],
            dilations=list(op.dilation),
            group=op.groups,
        ),
    )


def _linear(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    op, x = node.op, metas[0]
    assert isinstance(op, Linear)
    rows = x.steps * int(np.prod(x.shape[:-1]))
    args = [em.param(op.weight)] + ([em.param(op.bias)] if op.bias else [])
    flat = em.reshape(ins[0], [rows, x.shape[-1]])
    return em.unfold(em.emit("Gemm", [flat, *args], transB=1), node.meta)


def _charge(em: OnnxEmitter, op: LIF | LIFMembrane, x: str, v: str | None, dtype: str) -> str:
    reset = op.v_reset or 0.0
    tau = em.scalar(op.tau, dtype)
    if v is None and reset == 0.0:
        return em.emit("Div", [x, tau]) if op.decay_input else x
    if v is None:
        v = em.scalar(reset, dtype)
    leak = v if reset == 0.0 else em.emit("Sub", [v, em.scalar(reset, dtype)])
    if op.decay_input:
        return em.emit("Add", [v, em.emit("Div", [em.emit("Sub", [x, leak]), tau])])
    return em.emit("Add", [em.emit("Sub", [v, em.emit("Div", [leak, tau])]), x])


def _fire_reset(em: OnnxEmitter, op: LIF | LIFMembrane, h: str, dtype: str) -> tuple[str, str]:
    diff = em.emit("Sub", [h, em.scalar(op.v_threshold, dtype)])
    fired = em.emit("GreaterOrEqual", [diff, em.scalar(0.0, dtype)])
    s = em.emit("Cast", [fired], to=onnx_dtype(dtype))
    if op.v_reset is None:
        return s, em.emit("Sub", [h, em.emit("Mul", [em.scalar(op.v_threshold, dtype), s])])
    kept = em.emit("Mul", [h, em.emit("Sub", [em.scalar(1.0, dtype), s])])
    if op.v_reset == 0.0:
        return s, kept
    return s, em.emit("Add", [kept, em.emit("Mul", [em.scalar(op.v_reset, dtype), s])])


def _unroll(
    em: OnnxEmitter, op: LIF | LIFMembrane, ins: Ins, x: TensorMeta
) -> tuple[list[str], str]:
    """Spikes of every step (each (1, *S)) and the final membrane (1, *S)."""
    v: str | None = ins[1] if len(ins) == 2 else None
    spikes = []
    for x_t in em.split_time(ins[0], x.steps):
        s, v = _fire_reset(em, op, _charge(em, op, x_t, v, x.dtype), x.dtype)
        spikes.append(s)
    assert v is not None
    return spikes, v


def _lif(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    assert isinstance(node.op, LIF)
    spikes, _ = _unroll(em, node.op, ins, metas[0])
    return spikes[0] if len(spikes) == 1 else em.emit("Concat", spikes, axis=0)


def _lif_membrane(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    assert isinstance(node.op, LIFMembrane)
    return _unroll(em, node.op, ins, metas[0])[1]


def _heaviside(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    op, dtype = node.op, metas[0].dtype
    assert isinstance(op, Heaviside)
    h = ins[0] if op.threshold == 0.0 else em.emit("Sub", [ins[0], em.scalar(op.threshold, dtype)])
    return em.emit(
        "Cast", [em.emit("GreaterOrEqual", [h, em.scalar(0.0, dtype)])], to=onnx_dtype(dtype)
    )


def _operands(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> list[str]:
    """Inputs cast to the result dtype, with per-step ranks aligned after the time axis."""
    dtype, ndim = node.meta.dtype, max(m.ndim for m in metas)
    out = []
    for name, meta in zip(ins, metas, strict=True):
        if meta.dtype != dtype:
            name = em.emit("Cast", [name], to=onnx_dtype(dtype))
        if meta.ndim < ndim:
            name = em.emit("Unsqueeze", [name, em.ints(range(1, 1 + ndim - meta.ndim))])
        out.append(name)
    return out


def _binary(onnx_op: str, on_bool: str | None = None) -> ExportFn:
    """Elementwise ``onnx_op``; on bool results ``on_bool`` (ONNX arithmetic has no bool).

    torch's maximum/add of bools is logical or and mul is logical and.
    """

    def export(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
        op_type = onnx_op
        if node.meta.dtype == "bool":
            if on_bool is None:
                raise ExportError(f"{node.op.type_name} of bool tensors has no ONNX lowering")
            op_type = on_bool
        return em.emit(op_type, _operands(em, node, ins, metas))

    return export


def _blend(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    g, a, b = _operands(em, node, ins, metas)
    keep = em.emit("Sub", [em.scalar(1.0, node.meta.dtype), g])
    return em.emit("Add", [em.emit("Mul", [keep, a]), em.emit("Mul", [g, b])])


def _affine(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    op, dtype, y = node.op, metas[0].dtype, ins[0]
    assert isinstance(op, Affine)
    # Identity halves are skipped, as in the kernel, so 1 - x stays bitwise 1 - x.
    if op.scale != 1.0:
        y = em.emit("Mul", [em.scalar(op.scale, dtype), y])
    if op.offset != 0.0:
        y = em.emit("Add", [y, em.scalar(op.offset, dtype)])
    return y if y != ins[0] else em.emit("Identity", [y])


def _clamp(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    op, dtype = node.op, metas[0].dtype
    assert isinstance(op, Clamp)
    low = "" if op.min is None else em.scalar(op.min, dtype)
    high = "" if op.max is None else em.scalar(op.max, dtype)
    return em.emit("Clip", [ins[0], low, high])


def _exp(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    return em.emit("Exp", [ins[0]])


def _cast(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    assert isinstance(node.op, Cast)
    return em.emit("Cast", [ins[0]], to=onnx_dtype(node.op.dtype))


def _bn_terms(em: OnnxEmitter, op: BatchNorm, c: int) -> tuple[np.ndarray, np.ndarray]:
    """torch's per-channel (alpha, beta): alpha = w / sqrt(var + eps), beta = fma(-mean, alpha, b).

    float32 throughout, as ``batch_norm_cpu_collect_linear_and_constant_terms`` computes them.
    """
    var = to_numpy(em.graph.param(op.running_var)).astype(np.float32)
    mean = to_numpy(em.graph.param(op.running_mean)).astype(np.float32)
    inv = np.float32(1.0) / np.sqrt(var + np.float32(op.eps))
    alpha = inv if op.weight is None else inv * to_numpy(em.graph.param(op.weight))
    bias = np.zeros(c, np.float64) if op.bias is None else to_numpy(em.graph.param(op.bias))
    beta = bias.astype(np.float64) - mean.astype(np.float64) * alpha.astype(np.float64)
    return alpha.astype(np.float32), beta.astype(np.float32)


def _batchnorm(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    """y = fma(x, alpha, beta), computed in float64 and rounded once to float32.

    torch's CPU kernel evaluates eval-mode batch norm as one fused multiply-add per element
    (on FMA-capable CPUs). ONNX BatchNormalization rounds differently, and one flipped spike
    downstream is enough to decorrelate SAD's decoder, so the lowering reproduces the fma: the
    float32 product is exact in float64, leaving a single rounding to float32 (a double
    rounding of the sum differs only on exact float32 midpoints).
    """
    op, x = node.op, metas[0]
    assert isinstance(op, BatchNorm)
    if x.dtype != "float32":
        raise ExportError(f"BatchNorm on {x.dtype} has no exact lowering; cast to float32 first")
    alpha, beta = _bn_terms(em, op, x.shape[1])
    bcast = (x.shape[1], *([1] * (x.ndim - 2)))
    scale = em.const(alpha.astype(np.float64).reshape(bcast), "bn_alpha")
    shift = em.const(beta.astype(np.float64).reshape(bcast), "bn_beta")
    wide = em.emit("Cast", [ins[0]], to=onnx_dtype("float64"))
    y = em.emit("Add", [em.emit("Mul", [wide, scale]), shift])
    return em.emit("Cast", [y], to=onnx_dtype("float32"))


def _avgpool(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    op = node.op
    assert isinstance(op, AvgPool2d)
    (ph, pw) = op.padding
    attrs = {
        "kernel_shape": list(op.kernel_size),
        "strides": list(op.stride),
        "pads": [ph, pw, ph, pw],
        "ceil_mode": int(op.ceil_mode),
        "count_include_pad": int(op.count_include_pad),
    }
    return em.per_step(ins[0], metas[0], node.meta, lambda x: em.emit("AveragePool", [x], **attrs))


def _maxpool(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    op = node.op
    assert isinstance(op, MaxPool2d)
    (ph, pw) = op.padding
    attrs = {
        "kernel_shape": list(op.kernel_size),
        "strides": list(op.stride),
        "pads": [ph, pw, ph, pw],
        "dilations": list(op.dilation),
        "ceil_mode": int(op.ceil_mode),
    }
    return em.per_step(ins[0], metas[0], node.meta, lambda x: em.emit("MaxPool", [x], **attrs))


def _adaptive_matrix(size: int, out: int) -> np.ndarray:
    """(out, size) averaging matrix of torch's adaptive windows [floor(i*s/o), ceil((i+1)*s/o))."""
    m = np.zeros((out, size), np.float64)
    for i in range(out):
        lo, hi = (i * size) // out, -((-(i + 1) * size) // out)
        m[i, lo:hi] = 1.0 / (hi - lo)
    return m


def _adaptive_avgpool(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    op, x = node.op, metas[0]
    assert isinstance(op, AdaptiveAvgPool2d)
    (h, w), (oh, ow) = x.shape[2:], op.output_size
    if h % oh == 0 and w % ow == 0:
        k = [h // oh, w // ow]
        return em.per_step(
            ins[0], x, node.meta, lambda y: em.emit("AveragePool", [y], kernel_shape=k, strides=k)
        )
    # Overlapping windows: Y = A_h X A_w^T with the exact torch window bounds.
    rows = em.const(_adaptive_matrix(h, oh).astype(x.dtype), "rows")
    cols = em.const(_adaptive_matrix(w, ow).T.astype(x.dtype), "cols")
    return em.emit("MatMul", [em.emit("MatMul", [rows, ins[0]]), cols])


def _upsample(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    op, x = node.op, metas[0]
    assert isinstance(op, Upsample)
    if op.mode == "nearest":
        attrs = {
            "mode": "nearest",
            "coordinate_transformation_mode": "asymmetric",
            "nearest_mode": "floor",
        }
    else:
        ctm = "align_corners" if op.align_corners else "pytorch_half_pixel"
        attrs = {"mode": "linear", "coordinate_transformation_mode": ctm}
    if op.scale is not None:
        sizes = ["", em.const(np.array([1.0, 1.0, *op.scale], np.float32), "scales")]
    else:
        n = x.steps * x.shape[0]
        sizes = ["", "", em.ints([n, x.shape[1], *node.meta.shape[2:]])]
    return em.per_step(ins[0], x, node.meta, lambda y: em.emit("Resize", [y, *sizes], **attrs))


def _mean_t(em: OnnxEmitter, node: Node, ins: Ins, metas: Metas) -> str:
    return em.emit("ReduceMean", [ins[0], em.ints([0])], keepdims=1)


EXPORTERS: Mapping[type[Op], ExportFn] = {
    Conv2d: _conv2d,
    Linear: _linear,
    LIF: _lif,
    LIFMembrane: _lif_membrane,
    Heaviside: _heaviside,
    Add: _binary("Add", "Or"),
    Sub: _binary("Sub"),
    Mul: _binary("Mul", "And"),
    Div: _binary("Div"),
    Maximum: _binary("Max", "Or"),
    Blend: _blend,
    Affine: _affine,
    Clamp: _clamp,
    Exp: _exp,
    Cast: _cast,
    BatchNorm: _batchnorm,
    AvgPool2d: _avgpool,
    MaxPool2d: _maxpool,
    AdaptiveAvgPool2d: _adaptive_avgpool,
    Upsample: _upsample,
    MeanT: _mean_t,
}
