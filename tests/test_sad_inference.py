"""Inference fast paths of the SAD model give the bits of the plain (autograd-ready) paths."""

from __future__ import annotations

import pytest
import torch

from sad_deploy.sad import SADConfig, build_model
from sad_deploy.sad.neurons import MultiStepLIF, reset_neurons


def _stepwise(lif: MultiStepLIF, x: torch.Tensor, v: torch.Tensor | None) -> tuple:
    """The per-step reference: ``LIF.step`` on every time step."""
    spikes = []
    for t in range(x.shape[0]):
        s, v = lif.step(x[t], v)
        spikes.append(s)
    return torch.stack(spikes), v


@pytest.mark.parametrize("inplace", [False, True])
@pytest.mark.parametrize("tau", [2.0, 1.5, 3.0])
def test_multistep_inference_matches_the_step_loop_bitwise(inplace: bool, tau: float) -> None:
    gen = torch.Generator().manual_seed(int(tau * 10) + inplace)
    x = torch.randn(9, 2, 5, 7, 11, generator=gen) * 1.7 + 0.4
    x[x.abs() < 0.3] = 0.0
    lif = MultiStepLIF(tau=tau, inplace=inplace)
    with torch.no_grad():
        want1, v1 = _stepwise(lif, x, None)
        want2, v2 = _stepwise(lif, x, v1)  # the state carries over to a second call
        got1 = lif(x.clone())
        kept = lif.v
        assert kept is not None
        kept_bits = kept.clone()
        got2 = lif(x.clone())
    assert torch.equal(got1, want1) and torch.equal(got2, want2)
    assert lif.v is not None and lif.v.numpy().tobytes() == v2.numpy().tobytes()
    assert torch.equal(kept, kept_bits), "a returned state must not change on the next call"
    assert set(got2.unique().tolist()) <= {0.0, 1.0}


def test_non_inplace_inference_leaves_its_input_alone() -> None:
    x = torch.randn(4, 3, 8) + 0.8
    before = x.clone()
    with torch.no_grad():
        MultiStepLIF(inplace=False)(x)
    assert torch.equal(x, before)


@pytest.mark.parametrize("chunk", [1, 2, 5])
def test_first_stage_in_image_chunks_is_bitwise_the_whole_batch(chunk: int) -> None:
    torch.manual_seed(0)
    model = build_model(SADConfig.load("tiny"))
    for m in model.modules():  # spread BN so that the stage's LIFs fire
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_var.fill_(0.05)
    stem, t = model.encoder.patch_embed, model.encoder.repeat_t
    images = torch.rand(6, 3, *model.cfg.image.final_dim)
    with torch.no_grad():
        whole = stem.first_stage(images, t, None)
        reset_neurons(model)
        parts = stem.first_stage(images, t, chunk)
    assert whole.shape[:2] == (t, 6)
    assert torch.equal(parts, whole)
