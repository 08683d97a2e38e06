"""Small building blocks shared by the SAD modules."""

from __future__ import annotations

import torch
from torch import nn


def batch_norm_fresh(bn: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """``bn(x)`` for an `x` nothing else reads (a conv's fresh output).

    In inference the result overwrites `x`. It goes through the same aten kernel as ``bn(x)``,
    so the values are bitwise equal, and one full-size buffer less is written (1.5 GB after the
    official encoder's first expanding conv; the process peak itself sits inside that conv).
    """
    inplace = (
        isinstance(bn, nn.BatchNorm2d)
        and not bn.training
        and bn.affine
        and bn.running_mean is not None
        and not torch.is_grad_enabled()
        and not isinstance(x, torch.fx.Proxy)
        and x.is_contiguous()
    )
    if not inplace:
        return bn(x)
    empty = x.new_empty(0)
    torch.ops.aten.native_batch_norm.out(
        x, bn.weight, bn.bias, bn.running_mean, bn.running_var, False, 0.0, bn.eps,
        out=x, save_mean=empty, save_invstd=empty.clone(),
    )  # fmt: skip
    return x


def can_add_into(fresh: torch.Tensor, x: torch.Tensor) -> bool:
    """Whether ``fresh.add_(x)`` may replace ``fresh + x`` (or ``x + fresh``).

    For a `fresh` temporary nothing else reads (a block's last BN or LIF output), in eager
    inference: IEEE addition commutes, so the bits are the same, without a new full-size
    buffer. Callers keep the out-of-place sum for tracing, where its operand order is the graph's.
    """
    if torch.is_grad_enabled() or isinstance(fresh, torch.fx.Proxy):
        return False
    return x.dtype == fresh.dtype and x.shape == fresh.shape and fresh.is_contiguous()


class SeqToANN(nn.Sequential):
    """Apply stateless layers to a (T, B, ...) sequence by folding time into the batch.

    A Sequential subclass so that state_dict keys gain exactly one index level
    (``conv1.0.0.weight``), as the official spikingjelly container does.
    """

    def forward(self, x_seq: torch.Tensor) -> torch.Tensor:
        t, b = x_seq.shape[:2]
        y = x_seq.flatten(0, 1)
        after_conv = False
        for layer in self:
            y = batch_norm_fresh(layer, y) if after_conv else layer(y)
            after_conv = isinstance(layer, nn.Conv2d)
        return y.view(t, b, *y.shape[1:])


def conv3x3(cin: int, cout: int, stride: int = 1, bias: bool = False) -> nn.Conv2d:
    """3x3 convolution with 'same' padding."""
    return nn.Conv2d(cin, cout, kernel_size=3, stride=stride, padding=1, bias=bias)


def conv1x1(cin: int, cout: int, stride: int = 1, bias: bool = False) -> nn.Conv2d:
    """1x1 convolution."""
    return nn.Conv2d(cin, cout, kernel_size=1, stride=stride, bias=bias)


def seq_to_batch(x: torch.Tensor) -> torch.Tensor:
    """(B, S, ...) -> (S, B, ...): a frame sequence becomes the SNN time axis.

    The official code reshapes instead of permuting, which is only right for B = 1; for B = 1
    both give the same memory layout and hence the same arithmetic.
    """
    return x.transpose(0, 1).contiguous()


def batch_to_seq(x: torch.Tensor) -> torch.Tensor:
    """(S, B, ...) -> (B, S, ...), the inverse of :func:`seq_to_batch`."""
    return x.transpose(0, 1).contiguous()
