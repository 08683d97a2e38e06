"""Tests of sad_deploy.quantize: formats, integer LIF, kernels, calibration (weights elsewhere)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from hypothesis import given, settings
from hypothesis import strategies as st

from sad_deploy.errors import ProfileError, QuantizationError
from sad_deploy.quantize import (
    IntNumerics,
    align_input,
    calibrate_graded,
    decay_toward_zero,
    float32,
    int_conv2d,
    int_lif_run,
    int_lif_step,
    int_linear,
    lif_params_to_int,
    loihi,
    quantize_bias,
    quantize_graded,
    quantize_weights,
    saturate_bits,
    wrap_bits,
)
from sad_deploy.sad.neurons import LIF

GE = dataclasses.replace(loihi(), threshold_compare="ge", name="loihi_ge")
SIGMA = 2.0**-12  # weight scale: one LSB of v is 2^-18, the threshold 1 is 2^18 LSBs

Pair = int | tuple[int, int]
FAST = settings(max_examples=30, deadline=None)


def float_lif(x_seq: torch.Tensor, tau: float = 2.0, v_th: float = 1.0) -> tuple[list, list, list]:
    """SAD's float LIF in float64: returns per-step spikes, post-reset membranes, pre-step V."""
    neuron = LIF(tau=tau, v_threshold=v_th)
    v = torch.zeros_like(x_seq[0])
    spikes, membranes, previous = [], [], []
    for x in x_seq:
        previous.append(v)
        s, v = neuron.step(x, v)
        spikes.append(s)
        membranes.append(v)
    return spikes, membranes, previous


def decay_exact(v_prev: torch.Tensor, unit: float, tau: float) -> torch.Tensor:
    """Condition (v) of the exactness theorem, evaluated on the float membrane."""
    scaled = v_prev / unit * (1.0 - 1.0 / tau)
    return scaled == torch.round(scaled)


# ----------------------------------------------------------------------------- integer LIF


def test_int_lif_equals_float_lif_on_dyadic_inputs() -> None:
    g = torch.Generator().manual_seed(0)
    # X in [1.5, 3) on the 2^-6 grid: a neuron fires at least every 2nd step, so runs stay far
    # below the theorem's horizon floor(q / r) = 11 steps
    x_seq = (torch.randint(96, 192, (300, 64), generator=g) / 64.0).double()
    params = lif_params_to_int(2.0, 1.0, SIGMA, GE)
    assert (params.dv, params.du, params.v_th_int, params.exact) == (2048, 4096, 1 << 18, True)
    u_seq = torch.round(x_seq / 2.0 / params.v_unit).long()
    assert torch.equal(u_seq.double() * params.v_unit, x_seq / 2.0)
    run = int_lif_run(u_seq, params, GE)
    spikes, membranes, previous = float_lif(x_seq)
    assert all(bool(decay_exact(v, params.v_unit, 2.0).all()) for v in previous)
    assert torch.equal(run.spikes.double(), torch.stack(spikes))
    assert torch.equal(run.membranes.double() * params.v_unit, torch.stack(membranes))
    assert 0 < int(run.spikes.sum()) < run.spikes.numel()
    assert run.overflows.total == 0


@FAST
@given(seed=st.integers(0, 2**31 - 1))
def test_quantized_layer_then_lif_matches_float_until_decay_inexact(seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    t_steps, n_in, n_out = 40, 6, 5
    w_over_tau = torch.randint(-40, 60, (n_out, n_in), generator=g).double() / 32.0
    b_over_tau = torch.randint(-16, 24, (n_out,), generator=g).double() / 32.0
    s_seq = (torch.rand(t_steps, n_in, generator=g) < 0.4).long()
    qw = quantize_weights(w_over_tau, GE, "fc", scale=SIGMA)
    params = lif_params_to_int(2.0, 1.0, SIGMA, GE, "fc.lif")
    qb = quantize_bias(b_over_tau, GE, "fc", unit=params.v_unit)
    assert qw.stats.max_abs == 0.0 and qb.stats.max_abs == 0.0
    u_seq = align_input(int_linear(s_seq, qw.values), qw.exponents, GE.act_shift, -1)
    run = int_lif_run(u_seq, params, GE, bias=qb.values)
    x_seq = s_seq.double() @ (2.0 * w_over_tau).T + 2.0 * b_over_tau
    spikes, membranes, previous = float_lif(x_seq)
    exact = [bool(decay_exact(v, params.v_unit, 2.0).all()) for v in previous]
    horizon = exact.index(False) if False in exact else t_steps
    # increments are multiples of 2^13 LSBs and r = 1: no decay can be inexact before step 14
    assert horizon >= 14
    assert torch.equal(run.spikes[:horizon].double(), torch.stack(spikes[:horizon]))
    got = run.membranes[:horizon].double() * params.v_unit
    assert torch.equal(got, torch.stack(membranes[:horizon]))


def test_strict_comparator_fires_on_ties_and_early_only_within_one_mantissa_step() -> None:
    strict = loihi()
    p_gt = lif_params_to_int(2.0, 1.0, SIGMA, strict)
    p_ge = lif_params_to_int(2.0, 1.0, SIGMA, GE)
    theta = p_ge.v_th_int  # theta / nu = 2^18
    step = 1 << strict.threshold_shift
    # v > (m << 6) fires from (m << 6) + 1: the largest such threshold not above theta / nu
    assert p_gt.v_th_int == (p_gt.vth_mantissa << 6) + 1 == theta - step + 1
    h = torch.tensor([theta, theta + 1, theta - step + 1, theta - step])
    zero = torch.zeros(4, dtype=torch.int64)
    s_ge, _, _ = int_lif_step(h, zero, p_ge, GE)
    s_gt, _, _ = int_lif_step(h, zero, p_gt, strict)
    assert s_ge.tolist() == [1, 1, 0, 0] and s_gt.tolist() == [1, 1, 1, 0]


def test_strict_lif_matches_float_on_threshold_ties() -> None:
    # X on the 2^-3 grid: H hits theta = 1 exactly often (e.g. X = 2, or V = 1/2 then X = 3/2);
    # increments X / 2 are multiples of 2^14 LSBs, so 12 steps keep every decay exact
    g = torch.Generator().manual_seed(3)
    x_seq = (torch.randint(0, 20, (12, 512), generator=g) / 8.0).double()
    strict = loihi()
    params = lif_params_to_int(2.0, 1.0, SIGMA, strict)
    run = int_lif_run(torch.round(x_seq / 2.0 / params.v_unit).long(), params, strict)
    spikes, _, previous = float_lif(x_seq)
    ties = sum(int((v / 2 + x / 2 == 1.0).sum()) for v, x in zip(previous, x_seq, strict=True))
    assert ties > 100
    assert all(bool(decay_exact(v, params.v_unit, 2.0).all()) for v in previous)
    assert torch.equal(run.spikes.double(), torch.stack(spikes))


def test_decay_rounds_toward_zero_like_the_hardware() -> None:
    x = torch.arange(-5000, 5001, 7, dtype=torch.int64)
    for delta in (0, 1, 1365, 2048, 4095):
        p = [int(v) * (4096 - delta) for v in x]
        expected = [int(math.copysign(abs(q) >> 12, q)) for q in p]
        assert decay_toward_zero(x, delta, 4096).tolist() == expected


def test_lif_params_mapping_and_refusals() -> None:
    assert lif_params_to_int(2.0, 1.0, SIGMA, loihi()).dv == 2048
    odd = lif_params_to_int(3.0, 1.0, SIGMA, GE)
    assert odd.dv == 1365 and not odd.exact and abs(odd.tau_error) < 1e-2
    with pytest.raises(QuantizationError, match=r"enc\.lif"):
        lif_params_to_int(1.0, 1.0, SIGMA, GE, "enc.lif")  # dv = 4096 exceeds 12 bits
    with pytest.raises(QuantizationError, match="mantissa"):
        lif_params_to_int(2.0, 1.0, 2.0**-20, GE)  # threshold mantissa 2^20 > 17 bits
    with pytest.raises(QuantizationError, match="floating point"):
        lif_params_to_int(2.0, 1.0, SIGMA, float32())


def test_voltage_saturate_vs_wrap_with_counts() -> None:
    top = (1 << 23) - 1
    v = torch.tensor([top - 10, 100, -top], dtype=torch.int64)
    u = torch.tensor([top, 0, -top], dtype=torch.int64)
    sat = dataclasses.replace(GE, voltage_overflow="saturate")
    wrap = dataclasses.replace(GE, voltage_overflow="wrap")
    params = lif_params_to_int(1.0 + 1e-3, 1.0, SIGMA, GE)  # dv = 4092: almost no memory
    s_sat, v_sat, c_sat = int_lif_step(u, v, params, sat)
    s_wrap, v_wrap, c_wrap = int_lif_step(u, v, params, wrap)
    h = decay_toward_zero(v, params.dv, 4096) + u
    assert (c_sat.voltage, c_wrap.voltage, c_sat.current, c_wrap.current) == (2, 2, 0, 0)
    assert s_sat.tolist() == [1, 0, 0] and v_sat[0] == 0 and v_sat[2] == -(1 << 23)
    wrapped = [((int(x) + (1 << 23)) % (1 << 24)) - (1 << 23) for x in h]
    # up past the top wraps negative (no spike); down past the bottom wraps positive (spike)
    assert wrapped[0] < 0 < wrapped[2] and s_wrap.tolist() == [0, 0, 1]
    assert v_wrap.tolist() == [wrapped[0], wrapped[1], 0]


def test_current_wraps_at_24_bits() -> None:
    params = lif_params_to_int(2.0, 1.0, SIGMA, GE)
    u = torch.tensor([1 << 23, -(1 << 23) - 3, 5], dtype=torch.int64)
    zero = torch.zeros(3, dtype=torch.int64)
    s, v, counts = int_lif_step(u, zero, params, GE)
    # 2^23 wraps to -2^23; -2^23 - 3 wraps to 2^23 - 3, which is above threshold and fires
    assert s.tolist() == [0, 1, 0] and v.tolist() == [-(1 << 23), 0, 5] and counts.current == 2


# ----------------------------------------------------------------------------- width fitting


@FAST
@given(
    values=st.lists(st.integers(-(2**40), 2**40), min_size=1, max_size=50), bits=st.integers(2, 30)
)
def test_saturate_and_wrap_properties(values: list[int], bits: int) -> None:
    x = torch.tensor(values, dtype=torch.int64)
    lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    outside = sum(not lo <= v <= hi for v in values)
    sat, n_sat = saturate_bits(x, bits)
    wrp, n_wrp = wrap_bits(x, bits)
    assert n_sat == n_wrp == outside
    assert sat.tolist() == [min(max(v, lo), hi) for v in values]
    assert all(
        lo <= w <= hi and (w - v) % (1 << bits) == 0
        for v, w in zip(values, wrp.tolist(), strict=True)
    )


# ----------------------------------------------------------------------------- kernels


@pytest.mark.parametrize(
    ("stride", "padding", "dilation", "groups"),
    [(1, 0, 1, 1), (2, 1, 1, 1), (1, 2, 2, 2), ((2, 1), (0, 1), (1, 2), 4)],
)
def test_int_conv2d_equals_float_conv_on_small_integers(
    stride: Pair, padding: Pair, dilation: Pair, groups: int
) -> None:
    g = torch.Generator().manual_seed(7)
    x = torch.randint(0, 2, (2, 8, 9, 11), generator=g)
    w = torch.randint(-255, 256, (12, 8 // groups, 3, 3), generator=g)
    ref = F.conv2d(x.double(), w.double(), None, stride, padding, dilation, groups)
    for method in ("auto", "float64", "int64"):
        y = int_conv2d(x, w, stride, padding, dilation, groups, method=method)
        assert y.dtype == torch.int64 and torch.equal(y.double(), ref)


def test_int_kernels_stay_exact_beyond_float64() -> None:
    g = torch.Generator().manual_seed(8)
    x = torch.randint(-(2**28), 2**28, (1, 3, 6, 6), generator=g)
    w = torch.randint(-(2**28), 2**28, (2, 3, 3, 3), generator=g)
    hi, lo = torch.div(x, 2**14, rounding_mode="floor"), torch.remainder(x, 2**14)
    # each half is exact in float64 (bound < 2^53), so their recombination is the exact result
    exact = int_conv2d(hi, w, padding=1, method="float64") * 2**14 + int_conv2d(
        lo, w, padding=1, method="float64"
    )
    assert torch.equal(int_conv2d(x, w, padding=1), exact)
    with pytest.raises(QuantizationError, match="2\\^53"):
        int_conv2d(x, w, method="float64")
    with pytest.raises(QuantizationError, match="2\\^63"):
        int_linear(torch.full((1, 4), 2**31), torch.full((1, 4), 2**31))
    xl, wl = x.reshape(1, -1)[:, :27], w.reshape(2, -1)
    assert torch.equal(int_linear(xl, wl), (xl.unsqueeze(1) * wl.unsqueeze(0)).sum(-1))


def test_int_linear_equals_float_linear() -> None:
    g = torch.Generator().manual_seed(9)
    x = torch.randint(-3, 4, (5, 7, 30), generator=g)
    w = torch.randint(-255, 256, (11, 30), generator=g)
    assert torch.equal(int_linear(x, w).double(), F.linear(x.double(), w.double()))


def test_align_input_applies_exponent_and_act_shift() -> None:
    acc = torch.tensor([[[[3]], [[-3]], [[5]]]], dtype=torch.int64)  # NCHW, C = 3
    out = align_input(acc, torch.tensor([0, 2, -8]), act_shift=6, channel_axis=1)
    assert out.reshape(-1).tolist() == [3 * 64, -3 * 256, math.floor(5 / 4)]
    lin = align_input(torch.tensor([[1, -1]]), torch.tensor([1, -6]), act_shift=6, channel_axis=-1)
    assert lin.tolist() == [[128, -1]]
    fresh = acc.clone()
    inplace = align_input(fresh, torch.tensor([0, 2, -8]), act_shift=6, inplace=True)
    assert inplace.data_ptr() == fresh.data_ptr() and torch.equal(inplace, out)
    assert acc.reshape(-1).tolist() == [3, -3, 5]  # the default leaves its input alone


# ----------------------------------------------------------------------------- calibration


def test_graded_calibration_max_and_percentile() -> None:
    g = torch.Generator().manual_seed(10)
    x = torch.randn(20000, generator=g, dtype=torch.float64)
    num = dataclasses.replace(loihi(2), graded_spike_bits=8)
    by_max = calibrate_graded(x, num, "enc.out")
    assert (by_max.qmin, by_max.qmax, by_max.clip_fraction) == (-127, 127, 0.0)
    q, n = quantize_graded(x, by_max)
    assert n == 0 and int(q.abs().max()) == 127
    assert float((q.double() * by_max.scale - x).abs().max()) <= by_max.scale / 2 + 1e-15
    by_pct = calibrate_graded(x, num, "enc.out", method="percentile", percentile=99.0)
    assert by_pct.scale < by_max.scale and 0.005 < by_pct.clip_fraction < 0.015
    unsigned = calibrate_graded(x.abs(), num, "enc.out", power_of_two=True)
    assert (unsigned.qmin, unsigned.qmax) == (0, 255) and math.log2(unsigned.scale).is_integer()
    assert unsigned.clip_fraction == 0.0


def test_binary_spike_chip_refuses_graded_payloads() -> None:
    with pytest.raises(QuantizationError, match=r"bev\.proj.*binary spikes only"):
        calibrate_graded(np.ones(4), loihi(1), "bev.proj")


def test_invalid_numerics_raise_profile_error() -> None:
    with pytest.raises(ProfileError, match="weight_bits"):
        IntNumerics(weight_bits=1)
    with pytest.raises(ProfileError, match="voltage_overflow"):
        IntNumerics(voltage_overflow="clip")  # type: ignore[arg-type]
    assert loihi(2).graded_spike_bits == 24 and loihi().weight_max == 255


@pytest.mark.parametrize("method", ["float64", "int64"])
def test_int_conv2d_in_batch_slices_equals_one_pass(
    method: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    import sad_deploy.quant.intops as intops

    g = torch.Generator().manual_seed(3)
    x = torch.randint(-50, 50, (7, 4, 9, 11), generator=g)
    w = torch.randint(-9, 9, (6, 2, 3, 3), generator=g)
    whole = int_conv2d(x, w, 2, 1, 1, 2, method=method)  # type: ignore[arg-type]
    monkeypatch.setattr(intops, "CONV_SLICE_BYTES", 1)  # one sample per slice
    sliced = int_conv2d(x, w, 2, 1, 1, 2, method=method)  # type: ignore[arg-type]
    assert torch.equal(sliced, whole) and whole.shape == (7, 6, 5, 6)
