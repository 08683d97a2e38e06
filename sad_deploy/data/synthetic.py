"""Synthetic multi-camera driving samples with the official SAD/ST-P3 tensor conventions.

One sample (`make_sample`), for S = past_frames, F = future_frames, N cameras, M candidates:

    image              (S, N, 3, H, W) float32  ImageNet-normalised RGB
    intrinsics         (S, N, 3, 3)    float32  K after resize and crop
    extrinsics         (S, N, 4, 4)    float32  sensor -> ego (x forward, y left, z up)
    future_egomotion   (S+F, 6)        float32  mat2pose_vec(inverse(pose_{t+1}) @ pose_t)
    segmentation       (S+F, 1, X, Y)  int64    vehicles, present ego frame
    pedestrian         (S+F, 1, X, Y)  int64
    instance           (S+F, X, Y)     int64    0 = background, 1.. vehicle ids
    centerness         (S+F, 1, X, Y)  float32
    offset, flow       (S+F, 2, X, Y)  float32  pixels, ignore_index off-instance
    hdmap              (2, X, Y)       int64    present frame: [lane_divider, drivable_area]
    gt_trajectory      (F+1, 3)        float32  (x lateral right, y forward, heading), t = 0..F
    sample_trajectory  (M, F+1, 3)     float32  sorted by final lateral x
    target_point       (2,)            float32  zeros, as nuScenes
    command            str             LEFT / FORWARD / RIGHT
    depth              (S, N, H/8, W/8) int64  depth bin per frustum column (``depth_bound`` only)

BEV cell (i, j) is at x = x0 + i*dx, y = y0 + j*dy in the present ego frame. ``collate`` adds the
batch axis; ``save_scene`` / ``load_scene`` store one sample as safetensors, strings in metadata.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save_file

from sad_deploy.data.camera import Rig, build_rig
from sad_deploy.data.depth import depth_targets
from sad_deploy.data.geometry import invert_rigid, mat2pose_vec, planar_pose_matrix
from sad_deploy.data.labels import expert_trajectory, hd_map, instance_targets, object_labels
from sad_deploy.data.render import RenderOptions, render_views
from sad_deploy.data.sampler import command_from_trajectory, sample_trajectories
from sad_deploy.data.scene import Scene, SceneConfig, generate_scene
from sad_deploy.errors import DataError

__all__ = [
    "SceneConfig",
    "SyntheticDataset",
    "collate",
    "load_scene",
    "make_sample",
    "sample_from_scene",
    "save_scene",
]

Sample = dict[str, torch.Tensor | str]
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)
SCENE_FORMAT = "sad_deploy.scene/1"


def normalise_image(rgb: np.ndarray) -> np.ndarray:
    """(..., 3, H, W) RGB in [0, 1] -> ImageNet-normalised, as torchvision Normalize does."""
    return (rgb - IMAGENET_MEAN[:, None, None]) / IMAGENET_STD[:, None, None]


def future_egomotion(scene: Scene, n_frames: int) -> np.ndarray:
    """(n_frames, 6) pose vectors of inverse(pose_{t+1}) @ pose_t (ego t -> ego t+1)."""
    poses = np.stack([planar_pose_matrix(*p) for p in scene.ego_pose[: n_frames + 1]])
    motion = invert_rigid(poses[1:]) @ poses[:-1]
    return mat2pose_vec(torch.from_numpy(motion)).numpy()


def _camera_inputs(
    scene: Scene, rig: Rig, config: SceneConfig, rng: np.random.Generator
) -> dict[str, np.ndarray]:
    options = RenderOptions(
        config.max_view_distance, config.image_noise_std, config.brightness_jitter
    )
    views = [render_views(scene, rig, t, options, rng) for t in range(config.past_frames)]
    s = config.past_frames
    arrays = {
        "image": normalise_image(np.stack([v.image for v in views])),
        "intrinsics": np.broadcast_to(rig.intrinsics, (s, *rig.intrinsics.shape)),
        "extrinsics": np.broadcast_to(rig.extrinsics, (s, *rig.extrinsics.shape)),
    }
    if config.depth_bound is not None:
        bound, ignore = config.depth_bound, config.ignore_index
        arrays["depth"] = np.stack([depth_targets(v.depth, bound, ignore) for v in views])
    return arrays


def sample_from_scene(
    scene: Scene, config: SceneConfig, rng: np.random.Generator, rig: Rig | None = None
) -> Sample:
    """Render and label a given scene (the sampler and the pixel noise draw from ``rng``)."""
    rig = rig if rig is not None else build_rig(config.camera_names, config.image_geometry())
    grid = config.bev_grid()
    n_frames = config.sequence_length
    arrays = _camera_inputs(scene, rig, config, rng)
    arrays["future_egomotion"] = future_egomotion(scene, n_frames)
    objects = object_labels(scene, grid, n_frames)
    arrays.update(objects)
    arrays.update(
        instance_targets(objects["instance"], config.centerness_sigma, config.ignore_index)
    )
    arrays["hdmap"] = hd_map(scene, grid)
    expert = expert_trajectory(scene, config.future_frames)
    arrays["gt_trajectory"] = expert
    arrays["sample_trajectory"] = sample_trajectories(
        rng,
        scene.ego_speed,
        scene.ego_curvature,
        config.n_trajectories,
        config.future_frames,
        config.frame_dt,
    )
    arrays["target_point"] = np.zeros(2)
    sample: Sample = {}
    for key, value in arrays.items():
        dtype = np.int64 if value.dtype == np.int64 else np.float32
        sample[key] = torch.from_numpy(np.ascontiguousarray(value, dtype=dtype))
    sample["command"] = command_from_trajectory(expert)
    return sample


def make_sample(config: SceneConfig, rng: np.random.Generator, rig: Rig | None = None) -> Sample:
    """Generate a new scene from ``rng`` and return its sample."""
    return sample_from_scene(generate_scene(config, rng), config, rng, rig)


class SyntheticDataset(torch.utils.data.Dataset[Sample]):
    """``n_samples`` synthetic samples; sample i depends only on (config, seed, i)."""

    def __init__(self, config: SceneConfig, n_samples: int, seed: int = 0) -> None:
        if n_samples < 0:
            raise DataError(f"SyntheticDataset: n_samples must be >= 0, got {n_samples}")
        self.config = config
        self.n_samples = n_samples
        self.seed = seed
        self._rig = build_rig(config.camera_names, config.image_geometry())

    def __len__(self) -> int:
        return self.n_samples

    def __getitem__(self, index: int) -> Sample:
        if not -self.n_samples <= index < self.n_samples:
            raise IndexError(f"sample {index} out of range for a dataset of {self.n_samples}")
        index %= self.n_samples
        rng = np.random.default_rng([self.seed, index])
        return make_sample(self.config, rng, self._rig)


def collate(samples: Sequence[Sample]) -> dict[str, torch.Tensor | list[str]]:
    """Stack samples along a new batch axis 0; string fields become lists."""
    if not samples:
        raise DataError("collate: got no samples; pass at least one")
    keys = set(samples[0])
    out: dict[str, torch.Tensor | list[str]] = {}
    for i, sample in enumerate(samples):
        if set(sample) != keys:
            raise DataError(
                f"collate: sample {i} has keys {sorted(sample)}, sample 0 has {sorted(keys)}"
            )
    for key in samples[0]:
        values = [s[key] for s in samples]
        if all(isinstance(v, str) for v in values):
            out[key] = [str(v) for v in values]
        elif all(isinstance(v, torch.Tensor) for v in values):
            out[key] = torch.stack([v for v in values if isinstance(v, torch.Tensor)])
        else:
            raise DataError(f"collate: field {key!r} mixes strings and tensors across samples")
    return out


def save_scene(sample: Sample, path: str | Path) -> None:
    """Write one sample to a safetensors file; string fields go into its metadata."""
    tensors = {k: v.contiguous() for k, v in sample.items() if isinstance(v, torch.Tensor)}
    strings = {k: v for k, v in sample.items() if isinstance(v, str)}
    metadata = {"format": SCENE_FORMAT, "strings": json.dumps(strings, sort_keys=True)}
    save_file(tensors, str(path), metadata=metadata)


def load_scene(path: str | Path) -> Sample:
    """Read a sample written by `save_scene`."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"scene file {path} does not exist; write one with save_scene()")
    try:
        with safe_open(str(path), framework="pt") as handle:
            metadata = handle.metadata() or {}
            sample: Sample = {key: handle.get_tensor(key) for key in handle.keys()}  # noqa: SIM118
    except (SafetensorError, OSError) as exc:
        raise DataError(f"scene file {path} is not a readable safetensors file: {exc}") from exc
    if metadata.get("format") != SCENE_FORMAT:
        raise DataError(
            f"scene file {path} has format {metadata.get('format')!r}, expected {SCENE_FORMAT!r}; "
            "regenerate it with save_scene()"
        )
    strings = json.loads(metadata.get("strings", "{}"))
    sample.update({str(k): str(v) for k, v in strings.items()})
    return sample
