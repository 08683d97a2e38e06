"""Depth supervision: the renderer's depth, the frustum-column bin targets and their loss."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from sad_deploy.data.camera import build_rig, project
from sad_deploy.data.depth import depth_targets
from sad_deploy.data.render import RenderOptions, render_frame, render_views
from sad_deploy.data.scene import VEHICLE, generate_scene
from sad_deploy.data.synthetic import collate, sample_from_scene
from sad_deploy.errors import ConfigError, DataError
from sad_deploy.sad import build_model
from sad_deploy.train.cache import CachedDataset, bev_bound, scene_config_for
from sad_deploy.train.losses import depth_loss
from sad_deploy.train.schedule import STAGE_LOSSES, LossRecipe, TrainConfig, task_losses
from sad_deploy.train.trainer import init_weights
from tests.test_synthetic import EXACT, TINY, _scene_with
from tests.test_train import flushed, one_thread, small_config  # noqa: F401 (autouse fixtures)

BINS = (2.0, 34.0, 2.0)  # 16 bins at 2, 4, .., 32 m


def test_depth_targets_hand_values() -> None:
    depth = np.full((1, 16, 16), np.inf)
    # Samples at pixels 0 and 15 of each axis; the window of pixel r covers r - 4 .. r + 3.
    depth[0, 0:4, 0:4] = 6.0  # bin 2
    depth[0, 2, 3] = 5.2  # the nearest surface of a window wins: bin 2 (4.2 / 2 -> 1.6 -> 2)
    depth[0, 13, 2] = 2.9  # -> rint(0.45) = bin 0
    depth[0, 12:16, 12:16] = 40.0  # beyond the last bin
    depth[0, 2, 14] = 33.2  # the last bin holds 32 m (rint(15.6) = 16 is out)
    targets = depth_targets(depth, BINS, ignore_index=255)
    assert targets.dtype == np.int64
    np.testing.assert_array_equal(targets, [[[2, 255], [0, 255]]])
    depth[0, 2, 14] = 32.9  # rint(15.45) = 15
    assert depth_targets(depth, BINS, ignore_index=255)[0, 0, 1] == 15


def test_rendered_depth_is_camera_z_and_labels_its_column() -> None:
    base = generate_scene(TINY, np.random.default_rng(3))
    scene = _scene_with(base, [(8.0, 0.0)], [VEHICLE])
    rig = build_rig(TINY.camera_names, TINY.image_geometry())
    options = RenderOptions(noise_std=0.0, brightness_jitter=0.0)
    views = render_views(scene, rig, scene.present, options)
    image, ids = render_frame(scene, rig, scene.present, options)
    assert np.array_equal(views.image, image) and np.array_equal(views.ids, ids)
    front = TINY.camera_names.index("CAM_FRONT")
    length, _, height = scene.agents.size[0]
    rear = np.array([[8.0 - length / 2, 0.0, height / 2]])  # the face the front camera sees
    u, v, z = project(rear, rig.intrinsics[front], rig.extrinsics[front])[0]
    row, col = round(v), round(u)
    assert ids[front, row, col] == 0
    assert views.depth[front, row, col] == pytest.approx(z, abs=0.02)
    seen = rig.ground_t[front] < options.max_distance  # the renderer draws no ground beyond
    ground = np.flatnonzero(seen & (views.ids[front].ravel() < 0))
    np.testing.assert_allclose(views.depth[front].ravel()[ground], rig.ground_t[front, ground])
    config = dataclasses.replace(EXACT, depth_bound=BINS)
    sample = sample_from_scene(scene, config, np.random.default_rng(0), rig)
    labels = sample["depth"]
    assert isinstance(labels, torch.Tensor)
    h, w = TINY.image_hw
    assert labels.shape == (TINY.past_frames, TINY.n_cameras, h // 8, w // 8)
    i = int(np.argmin(np.abs(np.linspace(0, h - 1, h // 8) - v)))
    j = int(np.argmin(np.abs(np.linspace(0, w - 1, w // 8) - u)))
    assert int(labels[scene.present, front, i, j]) == round((z - BINS[0]) / BINS[2])
    assert "depth" not in sample_from_scene(scene, EXACT, np.random.default_rng(0), rig)


def test_depth_loss_values_and_ignored_columns() -> None:
    logits = torch.zeros(1, 1, 1, 4, 2, 2, requires_grad=True)  # uniform over 4 bins
    target = torch.tensor([[[[[1, 255], [3, 255]]]]])
    assert float(depth_loss(logits, target).detach()) == pytest.approx(math.log(4.0))
    ignored = depth_loss(logits, torch.full_like(target, 255))
    ignored.backward()
    assert float(ignored.detach()) == 0.0 and logits.grad is not None and not logits.grad.any()
    with pytest.raises(DataError, match="depth logits"):
        depth_loss(logits, target[..., 0])


def test_depth_supervision_adds_the_depths_task() -> None:
    cfg = small_config()
    scenes = dataclasses.replace(scene_config_for(cfg), depth_bound=bev_bound(cfg.lift.d_bound))
    batch = collate([CachedDataset(scenes, 1, seed=5, progress=False)[0]])
    torch.manual_seed(0)
    model = build_model(cfg).train()
    init_weights(model)
    recipe = LossRecipe(depth_supervision=True)
    losses, _ = task_losses(model, batch, STAGE_LOSSES["perception"], recipe=recipe)
    assert set(losses) == {"segmentation", "pedestrian", "hdmap", "depths"}
    losses["depths"].backward()
    depth_head = [p.grad for n, p in model.named_parameters() if "depth_layer_2" in n]
    assert depth_head and all(g is not None and bool(g.abs().sum() > 0) for g in depth_head)
    del batch["depth"]
    with pytest.raises(ConfigError, match="depth_bound"):
        task_losses(model, batch, STAGE_LOSSES["perception"], recipe=recipe)
    assert TrainConfig(depth_supervision=True).loss_recipe().depth_supervision
    assert not TrainConfig().loss_recipe().depth_supervision  # official: GT_DEPTH False
