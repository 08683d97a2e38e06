"""scripts/vehicle_iou_frames.py: per-frame vehicle IoU and the held-still comparison."""

from __future__ import annotations

from types import ModuleType

import pytest
import torch

import sad_deploy.train.evaluate as evaluate_module
from sad_deploy.sad import build_model
from sad_deploy.sad.model import SAD
from sad_deploy.train.cache import CachedDataset, scene_config_for
from sad_deploy.train.schedule import Batch, forward_batch
from sad_deploy.train.trainer import init_weights
from tests.scripts_loader import load_script
from tests.test_train import flushed, one_thread, small_config  # noqa: F401 (autouse fixtures)


@pytest.fixture(scope="module")
def script() -> ModuleType:
    return load_script("vehicle_iou_frames")


def test_summary_hand_values(script: ModuleType) -> None:
    sums = {key: torch.zeros(2, dtype=torch.float64) for key in script.KEYS}
    sums["intersection"][:] = torch.tensor([3.0, 1.0])
    sums["union"][:] = torch.tensor([6.0, 4.0])
    sums["held_intersection"][:] = torch.tensor([3.0, 2.0])
    sums["held_union"][:] = torch.tensor([6.0, 5.0])
    sums["prob"][:] = torch.tensor([0.5, 1.0])
    out = script.summary(sums, 2)
    assert out["iou"] == [0.5, 0.25] and out["held_iou"] == [0.5, 0.4]
    assert out["pooled_iou"] == 0.4 and out["pooled_held_iou"] == round(5 / 11, 4)
    assert out["mean_probability"] == [0.25, 0.5] and out["n_samples"] == 2


def _noisy_forward(model: SAD, batch: Batch) -> dict[str, torch.Tensor | None]:
    """The model's outputs with seeded random vehicle logits (an untrained head gives zeros)."""
    out = forward_batch(model, batch)
    seg = out["segmentation"]
    assert seg is not None and isinstance(batch["image"], torch.Tensor)
    seed = int(batch["image"].abs().sum() * 1000) % 2**31  # the same for the same sample
    gen = torch.Generator().manual_seed(seed)
    return out | {"segmentation": 2.0 * torch.randn(seg.shape, generator=gen)}


def test_pooled_iou_is_the_evaluations_vehicle_iou(
    script: ModuleType, monkeypatch: pytest.MonkeyPatch
) -> None:
    torch.manual_seed(0)
    model = build_model(small_config())
    init_weights(model)
    data = CachedDataset(scene_config_for(small_config()), 2, seed=3, progress=False)
    monkeypatch.setattr(script, "forward_batch", _noisy_forward)
    monkeypatch.setattr(evaluate_module, "forward_batch", _noisy_forward)
    sums = script.frame_sums(model.eval(), data)
    assert sums["intersection"].shape == (model.n_future + 1,)
    assert torch.equal(sums["held_intersection"][0], sums["intersection"][0])
    assert 0 < float(sums["intersection"].sum()) < float(sums["union"].sum())
    metrics = evaluate_module.evaluate(model, data)
    pooled = float(sums["intersection"].sum() / sums["union"].sum())
    assert pooled == pytest.approx(metrics["iou_vehicle"], rel=1e-6)  # float32 in the metric
    present = float(sums["intersection"][0] / sums["union"][0])
    assert present == pytest.approx(
        metrics["iou_vehicle_present"], rel=1e-6
    )  # float32 in the metric
