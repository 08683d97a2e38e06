"""Fidelity against the official SAD implementation's stored outputs (exact tier).

Every stage is fed the stored input of the official run and must reproduce the stored output
bitwise; the end-to-end forward must reproduce every layer's spikes (by hash) and every output.

One value depends on the machine's BLAS, not on our code: the present-distribution head's
small convolutions run through MKL's sgemm, whose kernel choice (and so its rounding) depends
on the CPU. Where sgemm rounds as on the reference machine, the head is bitwise too; elsewhere
(seen on an AMD EPYC) it is at most ``HEAD_ULPS`` ulps of its largest value off, and SAD's
spiking layers amplify that chaotically. So the head is held to ``HEAD_ULPS`` ulps, and the
end-to-end run pins the head's output to the stored one (a no-op where it is bitwise already):
every other layer of the forward must then match bitwise.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from sad_deploy.sad import SAD, load_checkpoint
from sad_deploy.sad.neurons import reset_neurons
from tests.official_ref import Bundle, SpikeRecorder, official_weights, reference_config

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def bundle(shared_dir: Path) -> Bundle:
    return Bundle(shared_dir)


@pytest.fixture(scope="module")
def model(shared_dir: Path) -> SAD:
    m = SAD(reference_config()).eval()
    load_checkpoint(m, official_weights(shared_dir), strict=False)
    return m


HEAD_ULPS = 2
"""Largest distance of the distribution head's output from the stored one (``_ulps``)."""


def _exact(a: torch.Tensor, b: torch.Tensor) -> None:
    assert a.shape == b.shape
    assert torch.equal(a, b), f"max |diff| {(a - b).abs().max().item():.3g}"


def _ulps(a: torch.Tensor, b: torch.Tensor) -> float:
    """max |a - b| in float32 ulps of max |b|: a sum's rounding scales with its largest terms."""
    assert a.shape == b.shape and a.dtype == b.dtype == torch.float32
    _, exponent = torch.frexp(b.abs().max())
    ulp = torch.finfo(torch.float32).eps * 2.0 ** (int(exponent) - 1)
    return float((a - b).abs().max()) / ulp


class _PinnedHead:
    """Replaces the distribution head's output with the stored one while active."""

    def __init__(self, model: SAD, stored: torch.Tensor) -> None:
        self.stored, self.ulps = stored, -1.0
        self._handle = model.present_distribution.register_forward_hook(self._pin)

    def _pin(self, _m: torch.nn.Module, _inp: object, out: torch.Tensor) -> torch.Tensor:
        self.ulps = _ulps(out, self.stored)
        return self.stored.clone()

    def close(self) -> None:
        self._handle.remove()


def test_geometry_buffers_match_the_official_model(model: SAD, bundle: Bundle) -> None:
    assert model.frustum.shape == (48, 26, 58, 3)
    assert model.bev_dimension.tolist() == [96, 96, 1]
    assert model.bev_start_position.tolist() == [-23.75, -23.75, 0.0]


@torch.no_grad()
def test_lift_splat_and_egomotion_stage(model: SAD, bundle: Bundle) -> None:
    from sad_deploy.sad.liftsplat import frustum_to_ego, lift_features, splat_sequence

    ego = bundle.t("in_future_egomotion")[:, :3].contiguous()
    geo = frustum_to_ego(model.frustum, bundle.t("in_intrinsics")[0], bundle.t("in_extrinsics")[0])
    lifted = lift_features(bundle.t("enc_feature"), bundle.t("enc_depth"))
    bev = splat_sequence(
        lifted.reshape(1, 3, 6, *lifted.shape[1:]),
        geo.unsqueeze(0),
        ego,
        (model.bev_resolution, model.bev_start_position, model.bev_dimension),
        0.5,
    )
    _exact(model.add_egomotion(bev, ego), bundle.t("bev_states"))


@torch.no_grad()
def test_distribution_dual_pathway_trunk_and_decoder_stages(model: SAD, bundle: Bundle) -> None:
    states = bundle.t("bev_states")
    reset_neurons(model)
    head = model.present_distribution
    stored = bundle.t("present_mu_log_sigma")
    assert _ulps(head.sample(states[:, 2:3].contiguous()).mu_log_sigma, stored) <= HEAD_ULPS
    mu, _ = head.split(stored)
    latent = mu.view(*mu.shape, 1, 1).expand(*mu.shape, *states.shape[-2:])
    reset_neurons(model)
    _exact(model.future_prediction.dual_lif(latent, states), bundle.t("dual_states").float())
    dual = bundle.t("dual_states").float()
    _exact(model.future_prediction.trunk(torch.cat([states, dual], dim=1)), bundle.t("trunk_out"))
    out = model.decoder(bundle.t("trunk_out"))
    for key in ("segmentation", "pedestrian", "hdmap", "costvolume"):
        _exact(out[key], bundle.t(f"out_{key}"))  # type: ignore[arg-type]


@torch.no_grad()
def test_end_to_end_forward_matches_every_spike_and_output(model: SAD, bundle: Bundle) -> None:
    recorder = SpikeRecorder(model)
    pinned = _PinnedHead(model, bundle.t("present_mu_log_sigma"))
    try:
        out = model(
            bundle.t("in_image_f16").float(),
            bundle.t("in_intrinsics"),
            bundle.t("in_extrinsics"),
            bundle.t("in_future_egomotion"),
        )
    finally:
        recorder.close()
        pinned.close()
    assert 0 <= pinned.ulps <= HEAD_ULPS
    assert recorder.binary
    expected = bundle.stats["spike_sha256_per_call"]
    # In eval the encoder's first stage (downsample1_1, ConvBlock1_1) runs two images at a time
    # (Encoder.first_stage_chunk), so its layers are called once per pair of images and their
    # hashes (each over all 18 images) cannot be compared call by call; the encoder's layers are
    # left out and its outputs are compared exactly below instead. Every other forward layer is
    # compared by hash.
    forward_layers = [n for n in expected if not n.startswith(("planning.", "encoder."))]
    assert len(forward_layers) == 45
    mismatched = [n for n in forward_layers if recorder.calls.get(n) != expected[n]]
    assert not mismatched, f"first diverging layers: {mismatched[:5]}"
    for key in (
        "depth_prediction",
        "cam_front",
        "segmentation",
        "pedestrian",
        "hdmap",
        "costvolume",
    ):
        _exact(out[key], bundle.t(f"out_{key}"))  # type: ignore[arg-type]
