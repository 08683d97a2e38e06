"""Tests of sad_deploy.quantize's weight and bias quantization: exponents, errors, refusals."""

from __future__ import annotations

import dataclasses
import itertools
import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from sad_deploy.errors import QuantizationError
from sad_deploy.quantize import (
    IntNumerics,
    calibrate_graded,
    choose_lif_scale,
    float32,
    lif_params_to_int,
    loihi,
    quantize_bias,
    quantize_graded,
    quantize_weights,
)

GE = dataclasses.replace(loihi(), threshold_compare="ge", name="loihi_ge")

FAST = settings(max_examples=30, deadline=None)


# ----------------------------------------------------------------------------- weights


def _brute_force_best(w: torch.Tensor, num: IntNumerics, scale: float) -> tuple[float, int] | None:
    """Smallest-error exponent among those that clip nothing, by trying every one."""
    best: tuple[float, int] | None = None
    for e in range(num.weight_exp_range[0], num.weight_exp_range[1] + 1):
        q = torch.round(w / (2.0**e * scale))
        if bool((q.abs() > num.weight_max).any()):
            continue
        err = float((w - q * 2.0**e * scale).norm())
        if best is None or err < best[0]:
            best = (err, e)
    return best


@FAST
@given(
    seed=st.integers(0, 2**31 - 1),
    bits=st.integers(2, 9),
    log_mag=st.floats(-6.0, 6.0),
    per_channel=st.booleans(),
)
def test_exponent_choice_is_brute_force_optimal(
    seed: int, bits: int, log_mag: float, per_channel: bool
) -> None:
    num = dataclasses.replace(loihi(per_channel=True), weight_bits=bits)
    g = torch.Generator().manual_seed(seed)
    w = torch.randn(4, 3, 3, 3, generator=g, dtype=torch.float64) * 2.0**log_mag
    scale = 0.75
    groups = list(w) if per_channel else [w]
    best = [_brute_force_best(group, num, scale) for group in groups]
    if None in best:  # no exponent in range avoids clipping: the request must be refused
        with pytest.raises(QuantizationError, match="exponent above"):
            quantize_weights(w, num, "conv", scale=scale, per_channel=per_channel)
        return
    qt = quantize_weights(w, num, "conv", scale=scale, per_channel=per_channel, max_rel_error=None)
    exps = qt.exponents.reshape(-1).tolist()
    deq = list(qt.dequantize()) if per_channel else [qt.dequantize()]
    for group, e, approx, found in zip(groups, exps, deq, best, strict=True):
        assert found is not None
        err, e_best = found
        assert float((group - approx).norm()) <= err * (1 + 1e-12)
        assert e == e_best  # nested grids: the smallest non-clipping exponent is the best
    assert int(qt.values.abs().max()) <= num.weight_max and qt.stats.n_saturated == 0


def test_error_decreases_with_bits_and_never_overflows() -> None:
    g = torch.Generator().manual_seed(3)
    w = torch.randn(16, 8, 3, 3, generator=g, dtype=torch.float64) * 0.2
    rms, max_abs = [], []
    for bits in range(2, 10):
        num = dataclasses.replace(loihi(), weight_bits=bits)
        qt = quantize_weights(w, num, "conv", scale=2.0**-8, max_rel_error=None)
        assert int(qt.values.abs().max()) <= num.weight_max and qt.stats.n_saturated == 0
        assert qt.values.dtype == torch.int64
        rms.append(qt.stats.rms)
        max_abs.append(qt.stats.max_abs)
        assert torch.allclose(qt.dequantize(), w, atol=qt.stats.max_abs, rtol=0)
    assert all(a >= b for a, b in itertools.pairwise(rms)) and rms[-1] < rms[0] / 50
    assert all(a >= b for a, b in itertools.pairwise(max_abs))


def test_per_channel_exponents_beat_per_tensor_on_unequal_channels() -> None:
    g = torch.Generator().manual_seed(4)
    w = torch.randn(4, 16, generator=g, dtype=torch.float64) * torch.tensor(
        [[1.0], [1e-2], [1e-3], [1e-4]]
    )
    num = loihi(per_channel=True)
    per_tensor = quantize_weights(
        w, num, "fc", scale=2.0**-10, per_channel=False, max_rel_error=None
    )
    per_chan = quantize_weights(w, num, "fc", scale=2.0**-10, max_rel_error=None)
    assert per_chan.exponents.shape == (4,) and per_tensor.exponents.shape == ()
    assert per_chan.stats.max_abs <= per_tensor.stats.max_abs
    assert per_chan.stats.n_zeroed < per_tensor.stats.n_zeroed


def test_two_bit_request_on_wide_range_layer_names_the_layer() -> None:
    g = torch.Generator().manual_seed(5)
    wide = torch.sign(torch.randn(64, 32, generator=g)) * 2.0 ** (
        -10 * torch.rand(64, 32, generator=g)
    )
    two_bit = dataclasses.replace(loihi(), weight_bits=2)
    with pytest.raises(QuantizationError, match=r"encoder\.stem\.conv1.*2-bit"):
        quantize_weights(wide, two_bit, "encoder.stem.conv1", scale=2.0**-10)
    assert (
        quantize_weights(wide, loihi(), "encoder.stem.conv1", scale=2.0**-10).stats.relative < 0.05
    )


def test_unreachable_exponent_and_per_channel_refusals_name_the_layer() -> None:
    with pytest.raises(QuantizationError, match=r"dec\.fc.*exponent above 7"):
        quantize_weights(torch.full((2, 2), 1e6), loihi(), "dec.fc")
    with pytest.raises(QuantizationError, match=r"dec\.fc.*per-channel"):
        quantize_weights(torch.ones(2, 2), loihi(), "dec.fc", per_channel=True)
    with pytest.raises(QuantizationError, match="NaN"):
        quantize_weights(torch.tensor([[float("nan")]]), loihi(), "dec.fc")


def test_tiny_and_zero_weights_use_the_lowest_exponent() -> None:
    qt = quantize_weights(torch.zeros(3, 3), loihi(), "z", max_rel_error=None)
    assert int(qt.exponents) == -6 and int(qt.values.abs().sum()) == 0 and qt.stats.relative == 0


def test_float_numerics_are_the_identity() -> None:
    w = torch.randn(5, 4, 3, 3)
    qt = quantize_weights(w, float32(), "conv")
    assert not qt.is_integer and torch.equal(qt.dequantize(), w) and qt.stats.max_abs == 0.0
    x = torch.randn(100)
    calib = calibrate_graded(x, float32(), "real")
    assert calib.identity and quantize_graded(x, calib) == (x, 0)


def test_bias_quantization_fits_mantissa_and_exponent() -> None:
    g = torch.Generator().manual_seed(6)
    unit = 2.0**-18
    b = torch.randn(200, generator=g, dtype=torch.float64) * 0.5
    qb = quantize_bias(b, loihi(), "conv.bias", unit=unit)
    assert int(qb.mantissa.min()) >= -4096 and int(qb.mantissa.max()) <= 4095
    assert int(qb.exponent.min()) >= 0 and int(qb.exponent.max()) <= 7
    half_step = 0.5 * torch.pow(2.0, qb.exponent.double()) * unit
    assert bool(((qb.dequantize() - b).abs() <= half_step).all())
    assert torch.equal(qb.values, qb.mantissa << qb.exponent)
    with pytest.raises(QuantizationError, match=r"conv\.bias"):
        quantize_bias(torch.tensor([3.0]), loihi(), "conv.bias", unit=unit)  # 3 * 2^18 > 4095 << 7


def test_choose_lif_scale_satisfies_every_constraint() -> None:
    for absmax in (1e-3, 0.3, 1.0, 7.9):
        scale = choose_lif_scale(absmax, 1.0, GE)
        w = torch.tensor([[absmax, -absmax / 3]])
        quantize_weights(w, GE, "l", scale=scale)
        params = lif_params_to_int(2.0, 1.0, scale, GE)
        assert params.exact and params.v_th_int <= 1 << (GE.voltage_bits - 1 - 3)
        assert math.log2(1.0 / scale).is_integer()
    with pytest.raises(QuantizationError):
        choose_lif_scale(1e5, 1.0, GE)
