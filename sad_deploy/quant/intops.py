"""Exact integer kernels on int64 tensors: width fitting, input alignment, linear and conv2d.

Width fitting (b bits, two's complement range [-2^(b-1), 2^(b-1) - 1]):

    saturate_bits(x, b) = clamp(x, -2^(b-1), 2^(b-1) - 1)
    wrap_bits(x, b)     = ((x + 2^(b-1)) mod 2^b) - 2^(b-1)

Both return the fitted tensor and how many elements were out of range.

Exactness of `int_linear` / `int_conv2d`. Every output is a sum of K products x*w (K = fan-in,
C_in/groups * kh * kw for a convolution). Every partial sum is bounded by
B = K * max|x| * max|w|. When B < 2^53 the products and partial sums are integers that float64
represents exactly, so a float64 GEMM/convolution in any summation order gives the exact result
(the double path is im2col + GEMM; cuDNN, which may use FFT or Winograd, is switched off).
When 2^53 <= B < 2^63 we fall back to unfold + int64 matmul, which is exact but slower.
B >= 2^63 cannot be represented and raises.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import torch
import torch.nn.functional as F

from sad_deploy.errors import QuantizationError
from sad_deploy.quant.numerics import OverflowMode

FLOAT64_EXACT_BOUND = 1 << 53
INT64_BOUND = 1 << 63

KernelMethod = Literal["auto", "float64", "int64"]


def _require_int64(x: torch.Tensor, what: str) -> None:
    """Raise unless ``x`` is an int64 tensor."""
    if x.dtype != torch.int64:
        raise QuantizationError(f"{what} must be an int64 tensor, got {x.dtype}; cast with .long()")


def saturate_bits(x: torch.Tensor, bits: int) -> tuple[torch.Tensor, int]:
    """Clamp ``x`` to the signed ``bits`` range; returns (clamped, number clamped)."""
    _require_int64(x, "saturate_bits input")
    lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    n = int(((x < lo) | (x > hi)).sum())
    return x.clamp(lo, hi), n


def wrap_bits(x: torch.Tensor, bits: int) -> tuple[torch.Tensor, int]:
    """Wrap ``x`` modulo 2^bits into the signed range; returns (wrapped, number wrapped)."""
    _require_int64(x, "wrap_bits input")
    half = 1 << (bits - 1)
    n = int(((x < -half) | (x >= half)).sum())
    # remainder with a positive divisor is floor-mod in torch, so the result is in [0, 2^bits)
    return torch.remainder(x + half, 1 << bits) - half, n


OVERFLOW_TABLE: dict[str, Callable[[torch.Tensor, int], tuple[torch.Tensor, int]]] = {
    "saturate": saturate_bits,
    "wrap": wrap_bits,
}


def fit_bits(x: torch.Tensor, bits: int, mode: OverflowMode) -> tuple[torch.Tensor, int]:
    """Fit ``x`` into ``bits`` by saturation or wrap-around, as ``mode`` says."""
    return OVERFLOW_TABLE[mode](x, bits)


def shift_left(
    x: torch.Tensor, shift: torch.Tensor | int, *, inplace: bool = False
) -> torch.Tensor:
    """x * 2^shift for integer shifts; a negative shift is an arithmetic right shift (floor).

    ``inplace`` overwrites ``x`` (the shift must broadcast to its shape): a fresh synaptic sum
    at official size is GBs, and a copy would hold it twice.
    """
    _require_int64(x, "shift_left input")
    s = torch.as_tensor(shift, dtype=torch.int64, device=x.device)
    scale = torch.pow(2, s.clamp(min=0))
    left = x.mul_(scale) if inplace else x * scale
    if bool((s < 0).any()):
        torch.div(left, torch.pow(2, (-s).clamp(min=0)), rounding_mode="floor", out=left)
    return left


def align_input(
    acc: torch.Tensor,
    exponent: torch.Tensor | int,
    act_shift: int,
    channel_axis: int = 1,
    *,
    inplace: bool = False,
) -> torch.Tensor:
    """Scale a synaptic sum into current units: acc * 2^(exponent + act_shift).

    ``exponent`` is a scalar or one exponent per output channel (broadcast along
    ``channel_axis``: 1 for NCHW conv outputs, -1 for linear outputs). With exponent >=
    -act_shift the shift is an exact left shift; otherwise low bits are dropped by a floor shift.
    ``inplace`` overwrites ``acc`` (for a sum nothing else reads).
    """
    e = torch.as_tensor(exponent, dtype=torch.int64, device=acc.device)
    if e.ndim == 1:
        shape = [1] * acc.ndim
        shape[channel_axis] = e.numel()
        e = e.reshape(shape)
    return shift_left(acc, e + act_shift, inplace=inplace)


def fan_in_bound(x: torch.Tensor, w: torch.Tensor, fan_in: int) -> int:
    """Upper bound fan_in * max|x| * max|w| on every partial sum of an integer dot product."""
    if x.numel() == 0 or w.numel() == 0:
        return 0
    return fan_in * int(x.abs().max()) * int(w.abs().max())


def _pick_method(bound: int, method: KernelMethod, where: str) -> Literal["float64", "int64"]:
    """Choose the exact evaluation path for a given partial-sum bound."""
    if bound >= INT64_BOUND:
        raise QuantizationError(
            f"{where}: partial sums may reach {bound} >= 2^63; reduce weight or input widths"
        )
    if method == "float64" and bound >= FLOAT64_EXACT_BOUND:
        raise QuantizationError(f"{where}: bound {bound} >= 2^53, float64 would not be exact")
    if method == "auto":
        return "float64" if bound < FLOAT64_EXACT_BOUND else "int64"
    return method


def int_linear(x: torch.Tensor, w: torch.Tensor, method: KernelMethod = "auto") -> torch.Tensor:
    """Exact y[..., o] = sum_i x[..., i] * w[o, i] on int64 tensors."""
    _require_int64(x, "int_linear input")
    _require_int64(w, "int_linear weight")
    path = _pick_method(fan_in_bound(x, w, w.shape[1]), method, "int_linear")
    if path == "float64":
        return torch.round(x.double() @ w.double().T).long()
    return x @ w.T


def int_conv2d(
    x: torch.Tensor,
    w: torch.Tensor,
    stride: int | tuple[int, int] = 1,
    padding: int | tuple[int, int] = 0,
    dilation: int | tuple[int, int] = 1,
    groups: int = 1,
    method: KernelMethod = "auto",
) -> torch.Tensor:
    """Exact 2-D cross-correlation (torch's conv2d semantics, zero padding) on int64 NCHW.

    The batch runs in slices whose im2col buffer and float64 result stay under
    ``CONV_SLICE_BYTES``, each written into the one int64 output: both paths lower to im2col,
    which for a whole official-size batch would take tens of GB. Samples are independent, so
    slicing changes no value.
    """
    _require_int64(x, "int_conv2d input")
    _require_int64(w, "int_conv2d weight")
    fan_in = w.shape[1] * w.shape[2] * w.shape[3]
    path = _pick_method(fan_in_bound(x, w, fan_in), method, "int_conv2d")
    args = (stride, padding, dilation, groups)
    oh, ow = _out_size(x, w, stride, padding, dilation)
    pixels = max(oh, 0) * max(ow, 0)
    per_sample = 8 * pixels * max(fan_in * max(groups, 1), w.shape[0])
    size = max(1, CONV_SLICE_BYTES // max(per_sample, 1))
    out = torch.empty((x.shape[0], w.shape[0], max(oh, 0), max(ow, 0)), dtype=torch.int64,
                      device=x.device)  # fmt: skip
    for start in range(0, x.shape[0], size):
        out[start : start + size] = _conv_slice(x[start : start + size], w, args, path)
    return out


CONV_SLICE_BYTES = 1 << 30
"""Largest im2col buffer, or float64 result, that one slice of `int_conv2d` may allocate."""


def _out_size(
    x: torch.Tensor,
    w: torch.Tensor,
    stride: int | tuple[int, int],
    padding: int | tuple[int, int],
    dilation: int | tuple[int, int],
) -> tuple[int, int]:
    """(height, width) of the conv output (torch's formula)."""
    (sh, sw), (ph, pw), (dh, dw) = _pair(stride), _pair(padding), _pair(dilation)
    h = (x.shape[2] + 2 * ph - dh * (w.shape[2] - 1) - 1) // sh + 1
    v = (x.shape[3] + 2 * pw - dw * (w.shape[3] - 1) - 1) // sw + 1
    return h, v


def _conv_slice(
    x: torch.Tensor, w: torch.Tensor, args: tuple[Any, Any, Any, int], path: str
) -> torch.Tensor:
    if path == "float64":
        # cuDNN may pick FFT/Winograd algorithms, which are not exact; the native path is GEMM
        with torch.backends.cudnn.flags(enabled=False):
            y = F.conv2d(x.double(), w.double(), None, *args)
        return torch.round_(y)  # exact integers; the caller's int64 copy converts them
    return _conv2d_unfold(x, w, *args)


def _pair(v: int | tuple[int, int]) -> tuple[int, int]:
    """Normalise an int-or-pair argument."""
    return (v, v) if isinstance(v, int) else (int(v[0]), int(v[1]))


def _conv2d_unfold(
    x: torch.Tensor,
    w: torch.Tensor,
    stride: int | tuple[int, int],
    padding: int | tuple[int, int],
    dilation: int | tuple[int, int],
    groups: int,
) -> torch.Tensor:
    """int64 convolution via im2col and integer matmul (exact below 2^63)."""
    n = x.shape[0]
    o, cg, kh, kw = w.shape
    (sh, sw), (ph, pw), (dh, dw) = _pair(stride), _pair(padding), _pair(dilation)
    oh, ow = _out_size(x, w, stride, padding, dilation)
    xp = F.pad(x, (pw, pw, ph, ph))
    # unfold by strided views: F.unfold has no int64 kernel
    cols = xp.unfold(2, dh * (kh - 1) + 1, sh).unfold(3, dw * (kw - 1) + 1, sw)
    cols = cols[..., ::dh, ::dw]  # (n, c, oh, ow, kh, kw)
    cols = cols.reshape(n, groups, cg, oh, ow, kh, kw).permute(0, 1, 3, 4, 2, 5, 6)
    cols = cols.reshape(n, groups, oh * ow, cg * kh * kw)
    wg = w.reshape(groups, o // groups, cg * kh * kw)
    y = torch.einsum("ngpk,gok->ngop", cols, wg)
    return y.reshape(n, o, oh, ow)
