"""Per-sample BEV labels, gt trajectory, command and sampled trajectories (official conventions)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from sad_deploy.data.nuscenes_geometry import (
    pose_matrix,
    quaternion_matrix,
    world_from_flat,
    yaw_of,
)
from sad_deploy.data.nuscenes_raster import fill_polygon
from sad_deploy.data.nuscenes_tables import CanMessages, NuScenesTables, Record
from sad_deploy.data.sampler import sample_trajectories as sample_candidates
from sad_deploy.sad.bev_grid import BevGrid

SAMPLE_INTERVAL_S = 0.5
WHEELBASE_TERM_M = 2.588  # the official curvature: kappa = 2 * steering / 2.588


class TrajectorySampler(Protocol):
    """Samples candidate ego trajectories; `sad_deploy.data.sampler.sample_trajectories` fits.

    Called with the initial speed v0 (m/s), curvature kappa (1/m, positive = left), the number
    of samples, of future steps and the step (s); returns (n_samples, n_steps + 1, 3) as
    (x lateral right, y forward, heading), sorted by final x. (The official code samples at
    dt/10 and keeps every 10th point; every sampled quantity is pointwise in time, so sampling
    at dt directly gives the same points.)
    """

    def __call__(
        self, v0: float, kappa: float, n_samples: int, n_steps: int, dt: float
    ) -> np.ndarray:
        """Return (n_samples, n_steps + 1, 3) trajectories."""
        ...


class ProjectSampler:
    """The project's trajectory sampler with its own seeded generator."""

    def __init__(self, seed: int = 0) -> None:
        """Seed the generator the candidates are drawn from."""
        self.rng = np.random.default_rng(seed)

    def __call__(
        self, v0: float, kappa: float, n_samples: int, n_steps: int, dt: float
    ) -> np.ndarray:
        """Delegate to `sad_deploy.data.sampler.sample_trajectories`."""
        return sample_candidates(self.rng, v0, kappa, n_samples, n_steps, dt)


def box_footprint(ann: Record, flat_from_world: np.ndarray) -> np.ndarray:
    """Bottom corners (4, 2) of an annotation box in the flat frame, devkit corner order."""
    w, length, h = ann["size"]
    local = np.array([[length, -w, -h], [length, w, -h], [-length, w, -h], [-length, -w, -h]]) / 2
    rot = flat_from_world[:3, :3] @ quaternion_matrix(ann["rotation"])
    centre = (
        flat_from_world[:3, :3] @ np.asarray(ann["translation"], float) + flat_from_world[:3, 3]
    )
    return (local @ rot.T + centre)[:, :2]


@dataclass
class FrameLabels:
    """Vehicle / pedestrian segmentation and vehicle instance ids of one frame (H, W)."""

    segmentation: np.ndarray
    pedestrian: np.ndarray
    instance: np.ndarray


def bev_labels(
    tables: NuScenesTables,
    sample: Record,
    grid: BevGrid,
    instance_map: dict[str, int],
    in_future: bool,
    filter_invisible: bool,
) -> FrameLabels:
    """Rasterise the sample's boxes; `instance_map` (token -> id) is shared across frames.

    Past/present frames drop boxes of visibility level 1 (0-40 %) when `filter_invisible`;
    future frames keep only instances already seen, as the official loader.
    """
    flat_from_world = np.linalg.inv(world_from_flat(tables.ego_pose_of(sample, "LIDAR_TOP")))
    out = FrameLabels(*(np.zeros(grid.shape, np.int64) for _ in range(3)))
    for token in sample["anns"]:
        ann = tables.get("sample_annotation", token)
        if filter_invisible and not in_future and str(ann["visibility_token"]) == "1":
            continue
        if in_future and ann["instance_token"] not in instance_map:
            continue
        category = ann["category_name"]
        targets: tuple[tuple[np.ndarray, int], ...]
        if "vehicle" in category:
            iid = instance_map.setdefault(ann["instance_token"], len(instance_map) + 1)
            targets = ((out.instance, iid), (out.segmentation, 1))
        elif "human" in category:
            instance_map.setdefault(ann["instance_token"], len(instance_map) + 1)
            targets = ((out.pedestrian, 1),)
        else:
            continue
        pix = grid.nuscenes_pixels(box_footprint(ann, flat_from_world))
        for canvas, value in targets:
            fill_polygon(canvas, pix, value)
    return out


def lidar_global_pose(tables: NuScenesTables, sample: Record) -> np.ndarray:
    """world_from_lidar at the sample's LIDAR_TOP reading (ego pose @ sensor calibration)."""
    sd = tables.sample_channel(sample, "LIDAR_TOP")
    ego = tables.get("ego_pose", sd["ego_pose_token"])
    calib = tables.get("calibrated_sensor", sd["calibrated_sensor_token"])
    return pose_matrix(ego) @ pose_matrix(calib)


def gt_trajectory(
    tables: NuScenesTables, present: Record, future: list[Record]
) -> tuple[np.ndarray, str]:
    """(n_future+1, 3) of (x, y, yaw) in the present lidar frame (x right, y forward), command.

    Row 0 is the present pose; missing future rows stay zero. The command is RIGHT when the
    final x >= 2 m, LEFT when <= -2 m, else FORWARD.
    """
    traj = np.zeros((len(future) + 1, 3), np.float64)
    lidar_from_world = np.linalg.inv(lidar_global_pose(tables, present))
    for i, rec in enumerate([present, *future]):
        rel = lidar_from_world @ lidar_global_pose(tables, rec)
        traj[i] = [rel[0, 3], rel[1, 3], yaw_of(rel[:3, :3])]
    final_x = traj[-1, 0]
    command = "RIGHT" if final_x >= 2 else "LEFT" if final_x <= -2 else "FORWARD"
    return traj.astype(np.float32), command


def sample_trajectories(
    sampler: TrajectorySampler,
    pose_msgs: CanMessages,
    steer_msgs: CanMessages,
    utime: int,
    location: str,
    n_future: int,
    n_samples: int,
) -> np.ndarray:
    """Candidates (n_samples, n_future+1, 3) from CAN-bus speed and steering at `utime`."""
    v0 = float(pose_msgs.nearest(utime)["vel"][0])
    steering = float(steer_msgs.nearest(utime)["value"])
    if location.startswith("singapore"):  # left-hand traffic: the official code flips the sign
        steering = -steering
    kappa = 2 * steering / WHEELBASE_TERM_M
    trajs = np.asarray(sampler(v0, kappa, n_samples, n_future, SAMPLE_INTERVAL_S))
    return trajs.astype(np.float32)
