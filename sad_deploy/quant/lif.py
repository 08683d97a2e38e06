"""SAD's LIF mapped onto a Loihi-style integer current-based LIF, and its integer step.

Float model (sad_deploy.sad.neurons; decay_input, hard reset to 0), X_t = W s_t + b:

    H_t = V_{t-1} + (X_t - V_{t-1}) / tau = (1 - 1/tau) V_{t-1} + X_t / tau
    S_t = 1[H_t >= theta],   V_t = H_t (1 - S_t)

Integer model (CUBA LIF, current decay disabled: du = 2^12, so u holds no memory):

    u_t  = fit_I(a_t * 2^(e + act_shift)),   a_t = sum w_int s_t          (align_input)
    v'_t = fit_V(D(v_{t-1}) + u_t + beta),    D(v) = trunc(v (2^12 - dv) / 2^12)
    s_t  = 1[v'_t >= theta_int],              v_t = v'_t (1 - s_t)

D rounds toward zero (sign(p) * (|p| >> 12)), as Lava's bit-accurate LIF does; fit_I, fit_V
saturate or wrap at the current/voltage widths (intops.fit_bits) and count overflows; we use the
exact two's-complement ranges (Lava leaves +2^23 unwrapped in u and clips v to +-(2^23 - 1),
which differs from us only at those two values). A strict hardware comparator (v > m << shift,
Lava) is written as theta_int = (m << shift) + 1.

Mapping: the 1/tau input scale is folded into the weights, W / tau ~= w_int 2^e sigma
(weights.quantize_weights with scale sigma). One LSB of v is then nu = sigma / 2^act_shift, and

    dv = 2^12 / tau,   beta = b / (tau nu),   theta_int = theta / nu  (= m << shift for "ge").

Exactness theorem. Suppose (i) W/tau = w_int 2^e sigma and b/tau = beta nu exactly, with
e + act_shift >= 0; (ii) tau divides 2^12, so dv = 2^12/tau exactly; (iii) theta = theta_int nu
exactly; (iv) no fit changes a value; (v) every decay is exact: v_{t-1} (2^12 - dv) = 0 mod 2^12.
Then v_t = V_t / nu and s_t = S_t for all t. Proof by induction from v_0 = V_0 = 0: by (ii, v)
D(v_{t-1}) = (1 - 1/tau) V_{t-1} / nu; by (i) u_t + beta = (X_t / tau) / nu; by (iv)
v'_t = H_t / nu; since nu > 0, v'_t >= theta_int iff H_t >= theta by (iii); resets agree.
(The float side must itself round nothing; float64 suffices, as every value is then an integer
of at most ~26 bits times nu.)

When does (v) hold? For tau = 2^r: if every per-step increment X_t/tau is a multiple of 2^q LSBs,
a membrane j steps after its last reset is a multiple of 2^(q - r(j-1)) LSBs, so the decay stays
exact while no neuron holds a non-zero membrane for more than floor(q / r) steps without
firing. E.g. tau = 2, theta = 1, sigma = 2^-12 (nu = 2^-18), increments on the 2^-7 grid:
q = 11, exact for runs of up to 11 steps. Outside (v) the integer model truncates the decay by
< 1 LSB per step. A strict comparator (v > m << shift) cannot express theta_int = theta/nu =
2^k; we take m = 2^(k - shift) - 1, i.e. theta_int = theta/nu - 2^shift + 1: the ties H_t = theta
(frequent when inputs sit on a coarse dyadic grid) fire as in the float model, and the integer
neuron fires early only for H_t in [theta - (2^shift - 1) nu, theta), a window far narrower
than the weight rounding error. (Taking theta_int = theta/nu + 1 instead misses every tie.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from sad_deploy.errors import QuantizationError
from sad_deploy.quant.intops import fit_bits
from sad_deploy.quant.numerics import IntNumerics, Numerics


@dataclass(frozen=True, slots=True)
class IntLIFParams:
    """Integer LIF constants of one layer (see the module docstring for the mapping)."""

    tau: float  # the float time constant asked for
    v_threshold: float  # the float threshold asked for
    du: int  # effective current decay; 2^decay_bits = no current memory
    dv: int  # effective voltage decay, 2^decay_bits / tau rounded
    vth_mantissa: int  # hardware register: threshold = mantissa << threshold_shift
    v_th_int: int  # spike iff v >= v_th_int (strict comparator: (vth_mantissa << shift) + 1)
    v_unit: float  # real value of one LSB of v: weight_scale / 2^act_shift
    threshold_error: float  # v_th_int * v_unit - v_threshold (real units)
    tau_error: float  # 2^decay_bits / dv - tau (0 when tau divides 2^decay_bits)

    @property
    def exact(self) -> bool:
        """Whether tau and the threshold map exactly (conditions (ii) and (iii))."""
        return self.threshold_error == 0.0 and self.tau_error == 0.0


@dataclass(frozen=True, slots=True)
class OverflowCounts:
    """Elements that left the current / voltage width in one or more steps (summable)."""

    current: int = 0
    voltage: int = 0

    def __add__(self, other: OverflowCounts) -> OverflowCounts:
        """Element-wise sum."""
        return OverflowCounts(self.current + other.current, self.voltage + other.voltage)

    @property
    def total(self) -> int:
        """current + voltage."""
        return self.current + self.voltage


@dataclass(frozen=True, slots=True, eq=False)
class IntLIFRun:
    """Result of `int_lif_run` over T steps."""

    spikes: torch.Tensor  # (T, ...) int64 in {0, 1}
    membranes: torch.Tensor  # (T, ...) int64, v_t after reset
    v: torch.Tensor  # final membrane
    overflows: OverflowCounts


def _int_only(numerics: Numerics, layer: str) -> IntNumerics:
    """Narrow to IntNumerics or explain that float targets run the float LIF."""
    if not isinstance(numerics, IntNumerics):
        raise QuantizationError(
            f"layer {layer}: numerics {numerics.name!r} are floating point; there is no integer "
            "LIF to build, run the float LIF kernel instead"
        )
    return numerics


def _threshold_register(target: float, numerics: IntNumerics, layer: str) -> tuple[int, int]:
    """Mantissa and effective integer threshold (spike iff v >= it) for ``target`` LSBs.

    A strict comparator fires at v >= (m << shift) + 1, which never equals a power-of-two
    target: the largest such value at or below ``target`` is taken (the smallest above it when
    that mantissa would be 0), so a membrane exactly at the threshold fires as in the float
    model. Ties are common: inputs on a coarse dyadic grid land on theta exactly.
    """
    step = 1 << numerics.threshold_shift
    strict = numerics.threshold_compare == "gt"
    mant = math.floor((target - 1) / step) if strict else round(target / step)
    if strict and mant < 1:
        mant = math.ceil((target - 1) / step)
    man_max = (1 << numerics.threshold_mantissa_bits) - 1
    if not 1 <= mant <= man_max:
        raise QuantizationError(
            f"layer {layer}: threshold is {target:.6g} LSBs of v, mantissa {mant} is outside "
            f"[1, {man_max}] on {numerics.name}; change the weight scale (choose_lif_scale)"
        )
    return mant, (mant << numerics.threshold_shift) + int(strict)


def lif_params_to_int(
    tau: float, v_threshold: float, weight_scale: float, numerics: Numerics, layer: str = ""
) -> IntLIFParams:
    """Integer constants for SAD's LIF(tau, v_threshold) with weights quantized at ``weight_scale``.

    Raises QuantizationError naming ``layer`` when tau, the threshold or the scale cannot be
    represented (tau < 1, dv beyond the decay width, mantissa out of range).
    """
    num = _int_only(numerics, layer)
    if not (tau >= 1.0 and math.isfinite(tau)) or not v_threshold > 0 or not weight_scale > 0:
        raise QuantizationError(
            f"layer {layer}: need tau >= 1, v_threshold > 0, weight_scale > 0; got tau={tau}, "
            f"v_threshold={v_threshold}, weight_scale={weight_scale}"
        )
    unity = num.decay_unity
    dv = round(unity / tau)
    if dv > unity - 1:
        raise QuantizationError(
            f"layer {layer}: tau={tau} needs dv={dv} but {num.name} voltage decays stop at "
            f"{unity - 1}; tau must be at least {unity / (unity - 1):.6f} on this chip"
        )
    v_unit = weight_scale / (1 << num.act_shift)
    mant, v_th_int = _threshold_register(v_threshold / v_unit, num, layer)
    return IntLIFParams(
        tau=tau,
        v_threshold=v_threshold,
        du=unity,
        dv=dv,
        vth_mantissa=mant,
        v_th_int=v_th_int,
        v_unit=v_unit,
        threshold_error=v_th_int * v_unit - v_threshold,
        tau_error=(unity / dv - tau) if dv > 0 else math.inf,
    )


def choose_lif_scale(
    weight_absmax: float, v_threshold: float, numerics: IntNumerics, headroom_bits: int = 3
) -> float:
    """Finest weight scale sigma = v_threshold * 2^-n (n >= 0) that the layer can use.

    Constraints: the threshold mantissa 2^n fits its width; theta_int = 2^(n + act_shift) leaves
    ``headroom_bits`` of voltage range above it; max |W/tau| = ``weight_absmax`` fits the weight
    range at the largest exponent. Being a power of two times theta keeps the threshold exact.
    """
    n_threshold = numerics.threshold_mantissa_bits - 1
    n_voltage = numerics.voltage_bits - 1 - headroom_bits - numerics.act_shift
    n = min(n_threshold, n_voltage)
    if weight_absmax > 0:
        biggest = numerics.weight_max * 2.0 ** numerics.weight_exp_range[1]
        n = min(n, math.floor(math.log2(biggest * v_threshold / weight_absmax)))
        while n >= 0 and weight_absmax / (v_threshold * 2.0**-n) >= biggest:
            n -= 1  # guard log2 rounding at exact powers of two
    if n < 0:
        raise QuantizationError(
            f"max |W/tau| = {weight_absmax:.4g} is too large against threshold {v_threshold} on "
            f"{numerics.name}: no scale fits both the weights and the voltage headroom"
        )
    return v_threshold * 2.0**-n


def decay_toward_zero(x: torch.Tensor, delta: int, unity: int) -> torch.Tensor:
    """D(x) = trunc(x (unity - delta) / unity): the hardware's decay multiply."""
    return torch.div(x * (unity - delta), unity, rounding_mode="trunc")


def int_lif_step(
    u_in: torch.Tensor,
    v: torch.Tensor,
    params: IntLIFParams,
    numerics: Numerics,
    *,
    bias: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, OverflowCounts]:
    """One integer LIF step; returns (spikes int64, v after reset, overflow counts).

    ``u_in`` is the aligned synaptic input (`align_input`: already shifted by e + act_shift);
    ``bias`` is the effective integer bias (`QuantizedBias.values`), added every step.
    """
    num = _int_only(numerics, "int_lif_step")
    if u_in.dtype != torch.int64 or v.dtype != torch.int64:
        raise QuantizationError(f"int_lif_step needs int64 u and v, got {u_in.dtype}, {v.dtype}")
    # current_bits 0: no current register, the input goes straight into v (fit there)
    u, n_u = (
        (u_in, 0)
        if num.current_bits == 0
        else fit_bits(u_in, num.current_bits, num.current_overflow)
    )
    h = decay_toward_zero(v, params.dv, num.decay_unity) + u
    if bias is not None:
        h = h + bias
    h, n_v = fit_bits(h, num.voltage_bits, num.voltage_overflow)
    spikes = (h >= params.v_th_int).long()
    return spikes, h * (1 - spikes), OverflowCounts(n_u, n_v)


def int_lif_run(
    u_seq: torch.Tensor,
    params: IntLIFParams,
    numerics: Numerics,
    *,
    v0: torch.Tensor | None = None,
    bias: torch.Tensor | None = None,
) -> IntLIFRun:
    """`int_lif_step` over the leading time axis of ``u_seq`` from membrane ``v0`` (None = 0)."""
    v = torch.zeros(u_seq.shape[1:], dtype=torch.int64, device=u_seq.device) if v0 is None else v0
    spikes, membranes, total = [], [], OverflowCounts()
    for t in range(u_seq.shape[0]):
        s, v, counts = int_lif_step(u_seq[t], v, params, numerics, bias=bias)
        spikes.append(s)
        membranes.append(v)
        total = total + counts
    if not spikes:
        empty = u_seq.new_zeros(u_seq.shape)
        return IntLIFRun(empty, empty, v, total)
    return IntLIFRun(torch.stack(spikes), torch.stack(membranes), v, total)
