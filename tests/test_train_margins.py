"""The spike-margin regulariser: what it measures, when it observes, and which way it pushes."""

from __future__ import annotations

import pytest
import torch

from sad_deploy.errors import ConfigError, DataError
from sad_deploy.sad.neurons import LIF, SPIKE_OBSERVERS, Heaviside, spike_fn
from sad_deploy.train.margins import MarginPenalty, spike_margins


def test_penalty_is_one_at_the_threshold_and_zero_beyond_the_width() -> None:
    penalty = MarginPenalty(width=0.5)
    # x = input - threshold: 0 -> 1, +-0.25 -> 0.5, +-0.5 and beyond -> 0
    penalty.observe(torch.tensor([0.0, 0.25, -0.25, 0.5, -2.0]))
    penalty.observe(torch.tensor([0.0]))
    assert penalty.value().item() == pytest.approx(((1 + 0.5 + 0.5) / 5 + 1.0) / 2)


def test_only_recorded_spikes_inside_the_block_are_observed() -> None:
    x = torch.tensor([0.05, -0.05, 3.0], requires_grad=True)
    with spike_margins(0.1) as penalty:
        spike_fn(x, "atan")
        spike_fn(x.detach(), "atan")  # not recorded by autograd: inference pays nothing
        with torch.no_grad():
            LIF()(x)
    assert len(penalty.terms) == 1
    assert penalty.value().item() == pytest.approx((0.5 + 0.5 + 0.0) / 3)
    assert not SPIKE_OBSERVERS  # unregistered on exit
    with pytest.raises(DataError, match="saw no thresholded value"):
        MarginPenalty(0.1).value()
    with pytest.raises(ConfigError, match="width"):
        MarginPenalty(0.0)


def test_gradient_moves_values_away_from_the_threshold_on_their_own_side() -> None:
    torch.manual_seed(0)
    layer = torch.nn.Linear(8, 64)
    unit = Heaviside()
    inputs = torch.randn(256, 8)
    opt = torch.optim.Adam(layer.parameters(), lr=0.01)
    before = layer(inputs).detach()
    for _ in range(50):
        with spike_margins(0.5) as penalty:
            unit(layer(inputs))
        opt.zero_grad()
        penalty.value().backward()
        opt.step()
    after = layer(inputs).detach()
    near = before.abs() < 0.5
    assert (after.abs() < 0.5).float().mean() < 0.5 * near.float().mean()
    moved = near & (after.abs() > before.abs())
    assert moved.sum() > 0.8 * near.sum()  # pushed outwards
    rate_before, rate_after = (before >= 0).float().mean(), (after >= 0).float().mean()
    assert abs(float(rate_after - rate_before)) < 0.1  # not by silencing or saturating the layer


def test_flushed_denormals_restores_the_callers_setting() -> None:
    from sad_deploy.denormals import denormals_are_flushed, flushed_denormals

    for before in (False, True):
        torch.set_flush_denormal(before)
        assert denormals_are_flushed() == before
        with flushed_denormals():
            assert denormals_are_flushed()
        assert denormals_are_flushed() == before
    torch.set_flush_denormal(False)  # the IEEE default that hypothesis needs
