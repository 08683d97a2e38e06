"""Elementwise kernels: pointwise arithmetic with numpy broadcasting of per-step shapes.

Operands are promoted to the IR's result dtype (numpy rules, ``ir.tensor.result_dtype``) and
per-step ranks are aligned after the time axis before torch broadcasting.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F

from sad_deploy.ir.ops_base import Op
from sad_deploy.ir.ops_elementwise import (
    Add,
    Affine,
    BatchNorm,
    Blend,
    Cast,
    Clamp,
    Div,
    Exp,
    Maximum,
    Mul,
    Sub,
)
from sad_deploy.ir.tensor import result_dtype
from sad_deploy.kernels.base import TORCH_DTYPES, Kernel, Params, align_ranks, fold_time, optional


def _operands(inputs: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, ...]:
    """Inputs in the common IR result dtype, with ranks aligned for broadcasting."""
    names = [str(x.dtype).removeprefix("torch.") for x in inputs]
    dtype = TORCH_DTYPES[result_dtype(*names)]
    return align_ranks(tuple(x.to(dtype) for x in inputs))


def _pointwise(fn: Callable[..., torch.Tensor]) -> Kernel:
    def kernel(op: Op, inputs: tuple[torch.Tensor, ...], params: Params) -> torch.Tensor:
        return fn(*_operands(inputs))

    return kernel


def _blend(g: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(1 - g) * a + g * b, in the spiking GRU's operand order."""
    return (1 - g) * a + g * b


def _affine(op: Affine, inputs: tuple[torch.Tensor, ...], params: Params) -> torch.Tensor:
    (x,) = inputs
    # Skipping the identity halves keeps e.g. Affine(scale=-1, offset=1) == 1 - x bitwise.
    y = x if op.scale == 1.0 else op.scale * x
    y = y if op.offset == 0.0 else y + op.offset
    return y.to(x.dtype)


def _clamp(op: Clamp, inputs: tuple[torch.Tensor, ...], params: Params) -> torch.Tensor:
    return torch.clamp(inputs[0], op.min, op.max)


def _exp(op: Exp, inputs: tuple[torch.Tensor, ...], params: Params) -> torch.Tensor:
    return torch.exp(inputs[0])


def _cast(op: Cast, inputs: tuple[torch.Tensor, ...], params: Params) -> torch.Tensor:
    return inputs[0].to(TORCH_DTYPES[op.dtype])


def _batchnorm(op: BatchNorm, inputs: tuple[torch.Tensor, ...], params: Params) -> torch.Tensor:
    """Eval-mode F.batch_norm with running statistics, on (T * N, C, ...)."""
    mean, var = params[op.running_mean], params[op.running_var]
    weight, bias = optional(params, op.weight), optional(params, op.bias)
    return fold_time(
        lambda x: F.batch_norm(x, mean, var, weight, bias, training=False, eps=op.eps),
        inputs[0],
    )


def batchnorm_into(op: BatchNorm, x: torch.Tensor, params: Params) -> torch.Tensor | None:
    """``_batchnorm`` written over its contiguous input x, or None where that is not possible.

    The same aten kernel as ``F.batch_norm`` in eval mode, hence the same bits, without a new
    full-size buffer (for callers that own x and read it no more).
    """
    weight, bias = optional(params, op.weight), optional(params, op.bias)
    if weight is None or bias is None or not x.is_contiguous() or not x.is_floating_point():
        return None
    flat, empty = x.flatten(0, 1), x.new_empty(0)
    torch.ops.aten.native_batch_norm.out(
        flat, weight, bias, params[op.running_mean], params[op.running_var], False, 0.0,
        op.eps, out=flat, save_mean=empty, save_invstd=empty.clone(),
    )  # fmt: skip
    return x


def add_into(inputs: tuple[torch.Tensor, ...], index: int) -> torch.Tensor:
    """``Add`` written over ``inputs[index]``, which already has the result's shape and dtype.

    IEEE addition commutes, so the bits are those of the out-of-place kernel.
    """
    target = inputs[index]
    operands = _operands(inputs)
    return target.add_(operands[1 - index])


KERNELS: dict[type[Op], Kernel] = {
    Add: _pointwise(torch.add),
    Sub: _pointwise(torch.sub),
    Mul: _pointwise(torch.mul),
    Div: _pointwise(torch.div),
    Maximum: _pointwise(torch.maximum),
    Blend: _pointwise(_blend),
    Affine: _affine,
    Clamp: _clamp,
    Exp: _exp,
    Cast: _cast,
    BatchNorm: _batchnorm,
}
