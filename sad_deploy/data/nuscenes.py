"""The real-data loader: nuScenes samples preprocessed exactly as the official SAD/ST-P3 loader.

`NuScenesDataset(dataroot, version, split_scenes, config, trajectory_sampler)[i]` returns a
dict of tensors for one window of `receptive_field + n_future` consecutive key frames:

| key | shape | notes |
|---|---|---|
| image | (R, N, 3, H, W) float | resized, cropped, ImageNet-normalised; R = receptive field |
| intrinsics | (R, N, 3, 3) | K scaled by the resize, principal point shifted by the crop |
| extrinsics | (R, N, 4, 4) | sensor -> flat lidar-ego frame (yaw-only ego pose at lidar time) |
| future_egomotion | (S, 6) | inverse(pose_{t+1}) @ pose_t as (tx,ty,tz,rx,ry,rz); 0 at the end |
| segmentation, pedestrian | (S, 1, X, Y) int64 | vehicle / human boxes in BEV (x rows, y cols) |
| instance | (S, X, Y) int64 | vehicle instance ids, consistent over the window |
| hdmap | (S, E, X, Y) float | map elements, default (lane_divider, drivable_area) |
| gt_trajectory | (F+1, 3) | present lidar frame (x right, y forward, yaw) |
| command | str | LEFT / FORWARD / RIGHT from the final gt lateral offset |
| sample_trajectory | (M, F+1, 3) | candidates from the CAN-bus speed and steering |
| centerness, offset | (S, 1, X, Y), (S, 2, X, Y) | instance centre heat map / offsets (255 off) |
| target_point | (2,) | zeros, as in nuScenes |
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from sad_deploy.data.labels import instance_targets
from sad_deploy.data.nuscenes_geometry import (
    ImagePrep,
    camera_extrinsics,
    egomotion,
    quaternion_matrix,
    yaw_of,
)
from sad_deploy.data.nuscenes_labels import (
    ProjectSampler,
    TrajectorySampler,
    bev_labels,
    gt_trajectory,
    sample_trajectories,
)
from sad_deploy.data.nuscenes_map import MapLayers, MapRaster, load_map
from sad_deploy.data.nuscenes_tables import CAN_BLACKLIST, NuScenesTables, Record, load_can_messages
from sad_deploy.errors import ConfigError, DataError
from sad_deploy.sad.bev_grid import BevGrid

if TYPE_CHECKING:
    from sad_deploy.sad.config import SADConfig

CAMERAS = (
    "CAM_FRONT_LEFT",
    "CAM_FRONT",
    "CAM_FRONT_RIGHT",
    "CAM_BACK_LEFT",
    "CAM_BACK",
    "CAM_BACK_RIGHT",
)
Bound = tuple[float, float, float]
_POLYGON_LAYERS = (
    "drivable_area",
    "road_segment",
    "road_block",
    "lane",
    "ped_crossing",
    "walkway",
    "carpark_area",
)
_LINE_LAYERS = ("lane_divider", "road_divider")
CENTERNESS_SIGMA = 3.0  # the official Gaussian width (cells) of the centerness target
IGNORE_INDEX = 255


@dataclass(frozen=True)
class NuScenesConfig:
    """Loader parameters; defaults are the paper's Planning config."""

    receptive_field: int = 3
    n_future: int = 6
    cameras: tuple[str, ...] = CAMERAS
    original_hw: tuple[int, int] = (900, 1600)
    final_hw: tuple[int, int] = (224, 480)
    resize_scale: float = 0.3
    top_crop: int = 46
    x_bound: Bound = (-50.0, 50.0, 0.5)
    y_bound: Bound = (-50.0, 50.0, 0.5)
    hdmap_elements: tuple[str, ...] = ("lane_divider", "drivable_area")
    filter_invisible_vehicles: bool = True
    n_trajectory_samples: int = 1800
    map_folder: Path | None = None

    def __post_init__(self) -> None:
        for name in self.hdmap_elements:
            if name not in _POLYGON_LAYERS + _LINE_LAYERS:
                raise ConfigError(
                    f"hdmap element {name!r} unknown; choose from {_POLYGON_LAYERS + _LINE_LAYERS}"
                )
        # The devkit patch is centred on the ego and mixes the x/y extents; keep them equal.
        if self.x_bound != self.y_bound or self.x_bound[0] != -self.x_bound[1]:
            raise ConfigError(
                f"x_bound {self.x_bound} and y_bound {self.y_bound} must be equal and centred on 0"
            )
        BevGrid(self.x_bound, self.y_bound)  # refuses bounds that are not whole cells

    @classmethod
    def from_sad_config(cls, cfg: SADConfig, **overrides: Any) -> NuScenesConfig:
        """Take the frame counts, image and BEV geometry from a model configuration."""
        values: dict[str, Any] = {
            "receptive_field": cfg.time_receptive_field,
            "n_future": cfg.n_future_frames,
            "cameras": tuple(cfg.image.names),
            "final_hw": tuple(cfg.image.final_dim),
            "resize_scale": cfg.image.resize_scale,
            "top_crop": cfg.image.top_crop,
            "x_bound": tuple(cfg.lift.x_bound),
            "y_bound": tuple(cfg.lift.y_bound),
            "n_trajectory_samples": cfg.planning.sample_num,
        }
        values.update(overrides)
        return cls(**values)

    @property
    def sequence_length(self) -> int:
        """Frames per item: receptive field plus future."""
        return self.receptive_field + self.n_future

    @property
    def grid(self) -> BevGrid:
        """The BEV label grid."""
        return BevGrid(self.x_bound, self.y_bound)


class NuScenesDataset(torch.utils.data.Dataset[dict[str, Any]]):
    """Windows of consecutive key frames of the given scenes, preprocessed as the official code."""

    def __init__(
        self,
        dataroot: str | Path,
        version: str,
        split_scenes: tuple[str, ...] | list[str] | None,
        config: NuScenesConfig | None = None,
        trajectory_sampler: TrajectorySampler | None = None,
    ) -> None:
        """Index `version` under `dataroot`; `split_scenes` None means every scene of the version.

        `trajectory_sampler` produces `sample_trajectory` (default: the project's sampler,
        seeded 0); it needs the CAN bus expansion under DATAROOT/can_bus.
        """
        self.config = config or NuScenesConfig()
        self.tables = NuScenesTables.load(dataroot, version)
        self.sampler = trajectory_sampler if trajectory_sampler is not None else ProjectSampler()
        self.prep = ImagePrep(
            self.config.original_hw,
            self.config.final_hw,
            self.config.resize_scale,
            self.config.top_crop,
        )
        self.samples = self._split_samples(split_scenes)
        self.windows = self._windows()
        self._maps: dict[str, MapLayers] = {}

    def _split_samples(self, split_scenes: tuple[str, ...] | list[str] | None) -> list[Record]:
        scenes = {s["name"]: s for s in self.tables.tables["scene"]}
        wanted = list(scenes) if split_scenes is None else list(split_scenes)
        missing = [name for name in wanted if name not in scenes]
        if missing:
            raise DataError(
                f"scenes {missing[:5]} are not in scene.json under "
                f"{self.tables.dataroot / self.tables.version}; "
                f"pick a split of this version (it holds {sorted(scenes)[:5]}...)"
            )
        blocked = {f"scene-{n:04d}" for n in CAN_BLACKLIST}
        keep = {scenes[n]["token"] for n in wanted if n not in blocked}
        rows = [s for s in self.tables.tables["sample"] if s["scene_token"] in keep]
        return sorted(rows, key=lambda s: (s["scene_token"], s["timestamp"]))

    def _windows(self) -> list[list[int]]:
        n = self.config.sequence_length
        out = []
        for start in range(len(self.samples) - n + 1):
            if len({self.samples[start + t]["scene_token"] for t in range(n)}) == 1:
                out.append(list(range(start, start + n)))
        return out

    def __len__(self) -> int:
        """Number of complete windows."""
        return len(self.windows)

    def __getitem__(self, index: int) -> dict[str, Any]:
        """Preprocess window `index`; see the module docstring for the keys."""
        if not 0 <= index < len(self.windows):
            raise IndexError(f"window {index} out of range 0..{len(self.windows) - 1}")
        cfg, idxs = self.config, self.windows[index]
        recs = [self.samples[i] for i in idxs]
        cams = [self._camera_inputs(rec) for rec in recs[: cfg.receptive_field]]
        labels = self._labels(recs)
        present = recs[cfg.receptive_field - 1]
        traj, command = gt_trajectory(self.tables, present, recs[cfg.receptive_field :])
        data: dict[str, Any] = {
            "image": torch.from_numpy(np.stack([c[0] for c in cams])),
            "intrinsics": torch.from_numpy(np.stack([c[1] for c in cams])),
            "extrinsics": torch.from_numpy(np.stack([c[2] for c in cams])),
            "future_egomotion": torch.from_numpy(np.stack([self._egomotion(i) for i in idxs])),
            **labels,
            "gt_trajectory": torch.from_numpy(traj),
            "command": command,
            "target_point": torch.zeros(2),
            "indices": torch.tensor(idxs),
        }
        data["sample_trajectory"] = torch.from_numpy(self._sampled(present))
        return data

    def _camera_inputs(self, rec: Record) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        lidar_pose = self.tables.ego_pose_of(rec, "LIDAR_TOP")
        images, intrinsics, extrinsics = [], [], []
        for cam in self.config.cameras:
            sd = self.tables.sample_channel(rec, cam)
            calib = self.tables.get("calibrated_sensor", sd["calibrated_sensor_token"])
            images.append(self.prep.load(self.tables.dataroot / sd["filename"]))
            intrinsics.append(self.prep.intrinsics(calib["camera_intrinsic"]))
            extrinsics.append(
                camera_extrinsics(
                    lidar_pose, self.tables.get("ego_pose", sd["ego_pose_token"]), calib
                )
            )
        return np.stack(images), np.stack(intrinsics), np.stack(extrinsics)

    def _labels(self, recs: list[Record]) -> dict[str, torch.Tensor]:
        instance_map: dict[str, int] = {}
        seg, ped, inst, hd = [], [], [], []
        for t, rec in enumerate(recs):
            frame = bev_labels(
                self.tables,
                rec,
                self.config.grid,
                instance_map,
                t >= self.config.receptive_field,
                self.config.filter_invisible_vehicles,
            )
            seg.append(frame.segmentation[None])
            ped.append(frame.pedestrian[None])
            inst.append(frame.instance)
            hd.append(self._hdmap(rec))
        # Centre and offset targets match the official ones; its flow needs the ego-motion warp
        # of frame t+1 into frame t, which is not implemented here, so flow is left out.
        targets = instance_targets(np.stack(inst), CENTERNESS_SIGMA, IGNORE_INDEX)
        return {
            "segmentation": torch.from_numpy(np.stack(seg)),
            "pedestrian": torch.from_numpy(np.stack(ped)),
            "instance": torch.from_numpy(np.stack(inst)),
            "hdmap": torch.from_numpy(np.stack(hd)).float(),
            **{k: torch.from_numpy(v) for k, v in targets.items() if k != "flow"},
        }

    @cached_property
    def _raster(self) -> MapRaster:
        (_, hx, rx), (_, hy, ry) = self.config.x_bound, self.config.y_bound
        return MapRaster(half_x=hx, half_y=hy, res_x=rx, res_y=ry)

    def _hdmap(self, rec: Record) -> np.ndarray:
        scene = self.tables.get("scene", rec["scene_token"])
        location = self.tables.scene_location(scene)
        if location not in self._maps:
            root = self.config.map_folder or self.tables.dataroot
            elements = self.config.hdmap_elements
            polys = tuple(e for e in elements if e in _POLYGON_LAYERS)
            lines = tuple(e for e in elements if e in _LINE_LAYERS)
            self._maps[location] = load_map(root, location, polys, lines)
        layers = self._maps[location]
        pose = self.tables.ego_pose_of(rec, "LIDAR_TOP")
        centre = (float(pose["translation"][0]), float(pose["translation"][1]))
        yaw = yaw_of(quaternion_matrix(pose["rotation"]))
        masks = [
            self._raster.line_mask(layers.lines[name], centre, yaw)
            if name in layers.lines
            else self._raster.polygon_mask(layers.polygons[name], centre, yaw)
            for name in self.config.hdmap_elements
        ]
        return np.stack(masks)

    def _egomotion(self, i: int) -> np.ndarray:
        rec = self.samples[i]
        nxt = self.samples[i + 1] if i + 1 < len(self.samples) else None
        if nxt is None or nxt["scene_token"] != rec["scene_token"]:
            return egomotion(self.tables.ego_pose_of(rec, "LIDAR_TOP"), None)
        return egomotion(
            self.tables.ego_pose_of(rec, "LIDAR_TOP"), self.tables.ego_pose_of(nxt, "LIDAR_TOP")
        )

    def _sampled(self, present: Record) -> np.ndarray:
        scene = self.tables.get("scene", present["scene_token"])
        root = self.tables.dataroot
        return sample_trajectories(
            self.sampler,
            load_can_messages(root, scene["name"], "pose"),
            load_can_messages(root, scene["name"], "steeranglefeedback"),
            int(present["timestamp"]),
            self.tables.scene_location(scene),
            self.config.n_future,
            self.config.n_trajectory_samples,
        )
