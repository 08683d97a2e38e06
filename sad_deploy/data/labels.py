"""BEV labels of a scene, all in the present ego frame (x forward, y left).

Cell (i, j) of every grid holds the point x = x0 + i*dx, y = y0 + j*dy (see `BevGrid`), the layout
the official loader produces (``fillPoly`` on (y, x)-swapped corners). A box covers the cells whose
centres fall inside it, plus the cell holding its centre so small pedestrians never vanish.
Instance targets follow the official definitions, in pixels:

    centerness = max_k exp(-((i - ic_k)^2 + (j - jc_k)^2) / sigma^2)
    offset     = (ic_k - i, jc_k - j)             on instance k's cells, ignore_index elsewhere
    flow_t     = c_k(t + 1) - c_k(t)              on instance k's cells at t, ignore_index elsewhere

with c_k = the rounded mean cell index of instance k. Because every frame is already drawn in the
present frame, the flow is the object's own motion (no ego-motion term to subtract).
"""

from __future__ import annotations

import numpy as np

from sad_deploy.data.scene import PEDESTRIAN, VEHICLE, Scene
from sad_deploy.sad.bev_grid import BevGrid


def to_present_frame(scene: Scene, poses: np.ndarray) -> np.ndarray:
    """World (..., 3) poses (x, y, yaw) expressed in the present ego frame."""
    x0, y0, yaw0 = scene.ego_pose[scene.present]
    c, s = np.cos(yaw0), np.sin(yaw0)
    dx, dy = poses[..., 0] - x0, poses[..., 1] - y0
    return np.stack([c * dx + s * dy, -s * dx + c * dy, poses[..., 2] - yaw0], axis=-1)


def rasterise_boxes(grid: BevGrid, size: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Occupancy (K, nx, ny) of boxes with (length, width) ``size`` at ego-frame ``poses``."""
    xs, ys = grid.cell_centres()
    dx = xs[None, :, None] - poses[:, 0, None, None]
    dy = ys[None, None, :] - poses[:, 1, None, None]
    c, s = np.cos(poses[:, 2])[:, None, None], np.sin(poses[:, 2])[:, None, None]
    inside = (np.abs(c * dx + s * dy) <= size[:, 0, None, None] / 2) & (
        np.abs(-s * dx + c * dy) <= size[:, 1, None, None] / 2
    )
    ci, cj = grid.cell_round_half_up(poses[:, 0], poses[:, 1])
    ok = (ci >= 0) & (ci < grid.nx) & (cj >= 0) & (cj < grid.ny)
    inside[np.flatnonzero(ok), ci[ok], cj[ok]] = True
    return inside


def object_labels(scene: Scene, grid: BevGrid, n_frames: int) -> dict[str, np.ndarray]:
    """Vehicle / pedestrian segmentation (T, 1, X, Y) and vehicle instance ids (T, X, Y)."""
    agents = scene.agents
    seg = np.zeros((n_frames, 1, grid.nx, grid.ny), dtype=np.int64)
    ped = np.zeros_like(seg)
    instance = np.zeros((n_frames, grid.nx, grid.ny), dtype=np.int64)
    if len(agents) == 0:
        return {"segmentation": seg, "pedestrian": ped, "instance": instance}
    local = to_present_frame(scene, agents.poses[:n_frames])  # (T, K, 3)
    reach = 0.5 * np.hypot(grid.nx * grid.step[0], grid.ny * grid.step[1]) + 10.0
    near = np.flatnonzero(np.any(np.hypot(local[..., 0], local[..., 1]) < reach, axis=0))
    masks = np.stack(
        [rasterise_boxes(grid, agents.size[near], local[t, near]) for t in range(n_frames)]
    )
    kinds = agents.kind[near]
    seg[:, 0] = masks[:, kinds == VEHICLE].any(axis=1)
    ped[:, 0] = masks[:, kinds == PEDESTRIAN].any(axis=1)
    vehicles = np.flatnonzero((kinds == VEHICLE) & masks.any(axis=(0, 2, 3)))
    for new_id, k in enumerate(vehicles, start=1):
        instance[masks[:, k]] = new_id
    return {"segmentation": seg, "pedestrian": ped, "instance": instance}


def instance_targets(
    instance: np.ndarray, sigma: float, ignore_index: int
) -> dict[str, np.ndarray]:
    """Centerness (T, 1, X, Y), offset (T, 2, X, Y) and flow (T, 2, X, Y) from instance ids."""
    n_frames, nx, ny = instance.shape
    ii, jj = np.meshgrid(
        np.arange(nx, dtype=np.float64), np.arange(ny, dtype=np.float64), indexing="ij"
    )
    centerness = np.zeros((n_frames, 1, nx, ny), dtype=np.float32)
    offset = np.full((n_frames, 2, nx, ny), float(ignore_index), dtype=np.float32)
    flow = np.full_like(offset, float(ignore_index))
    for inst_id in range(1, int(instance.max()) + 1):
        centres: list[tuple[float, float] | None] = []
        for t in range(n_frames):
            mask = instance[t] == inst_id
            if not mask.any():
                centres.append(None)
                continue
            ic, jc = np.round(ii[mask].mean()), np.round(jj[mask].mean())
            centres.append((ic, jc))
            g = np.exp(-((ii - ic) ** 2 + (jj - jc) ** 2) / sigma**2)
            centerness[t, 0] = np.maximum(centerness[t, 0], g)
            offset[t, 0, mask] = (ic - ii)[mask]
            offset[t, 1, mask] = (jc - jj)[mask]
        for t in range(n_frames - 1):
            now, nxt = centres[t], centres[t + 1]
            if now is not None and nxt is not None:
                mask = instance[t] == inst_id
                flow[t, 0, mask] = nxt[0] - now[0]
                flow[t, 1, mask] = nxt[1] - now[1]
    return {"centerness": centerness, "offset": offset, "flow": flow}


def hd_map(scene: Scene, grid: BevGrid) -> np.ndarray:
    """Present-frame map (2, X, Y) int64: channel 0 lane dividers, channel 1 drivable area."""
    x0, y0, yaw0 = scene.ego_pose[scene.present]
    xs, ys = grid.cell_centres()
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    c, s = np.cos(yaw0), np.sin(yaw0)
    _, road_d = scene.road.to_road(x0 + c * gx - s * gy, y0 + s * gx + c * gy)
    drivable = np.abs(road_d) <= scene.road.half_width
    offsets, _ = scene.road.dividers()
    half_cell = 0.5 * max(grid.step)
    divider = np.zeros_like(drivable)
    for offset in offsets:
        divider |= np.abs(road_d - offset) < half_cell
    return np.stack([divider, drivable]).astype(np.int64)


def expert_trajectory(scene: Scene, n_future: int) -> np.ndarray:
    """Ego poses at t = 0..F (F+1, 3): (x lateral right, y forward, heading) in the present frame.

    This is the nuScenes lidar-axis convention of the official ``gt_trajectory``.
    """
    p = scene.present
    local = to_present_frame(scene, scene.ego_pose[p : p + n_future + 1])
    heading = np.angle(np.exp(1j * local[:, 2]))
    return np.stack([-local[:, 1], local[:, 0], heading], axis=-1)
