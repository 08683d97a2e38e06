"""Planning metrics: L2 error and collision rates at 1/2/3 s, as ST-P3's ``PlanningMetric``.

Coordinate conventions (those of the official code, which SAD reuses):

* trajectories are (x lateral, positive to the right; y forward) in metres, one point per 0.5 s
  future step, the present point excluded;
* the BEV occupancy grid has rows along the ego's forward axis (``x_bound``) and columns along its
  left axis (``y_bound``); a trajectory point maps to row ``(y - bx0) / dx0`` and column
  ``(-x - bx1) / dx1`` (the lateral flip), where ``bx = lower + step / 2`` is the first cell centre;
* the ego footprint is the rectangle ``length x width`` whose centre sits ``rear_offset`` (0.5 m)
  ahead of the trajectory point, rasterised once at the origin (cells whose integer index lies
  inside the polygon, even-odd rule as ``skimage.draw.polygon``) and then shifted by the point.

Per step t and sample b the metric counts:

* ``obj_col``: the occupancy at the point's own cell (index truncated toward zero, the step
  skipped when outside the grid);
* ``obj_box_col``: any occupied cell under the shifted footprint (indices truncated, then clamped
  to the grid);

both only where the *ground-truth* footprint does not already collide (labels that put an object
on the ego's own future path are not held against the planner). ``compute`` divides by the number
of samples; a horizon of k seconds is the mean over its first 2k steps, as ``evaluate.py`` reports.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from sad_deploy.errors import DataError
from sad_deploy.sad.bev_grid import BevGrid, EgoBox, box_cells


def ego_footprint_cells(grid: BevGrid, ego: EgoBox) -> torch.Tensor:
    """Integer (row, col) cells of the ego box at the origin, shape (K, 2), row-major order.

    The corners go to cells with float64 bx / dx, as the official metric's Python floats.
    """
    return torch.from_numpy(box_cells(grid, ego, precision=np.float64))


def box_collisions(
    traj: torch.Tensor, occupancy: torch.Tensor, footprint: torch.Tensor, grid: BevGrid
) -> torch.Tensor:
    """(T,) bool: any occupied cell under the footprint shifted to each (x lateral, y fwd) point."""
    dx = torch.tensor(grid.step, dtype=torch.float32)
    shift = torch.stack([traj[:, 1], -traj[:, 0]], dim=1).float().cpu() / dx
    cells = (shift[:, None, :].double() + footprint[None].double()).long()
    rows = cells[..., 0].clamp(0, grid.shape[0] - 1)
    cols = cells[..., 1].clamp(0, grid.shape[1] - 1)
    steps = torch.arange(traj.shape[0])[:, None]
    return occupancy.cpu().bool()[steps, rows, cols].any(dim=1)


def point_collisions(
    traj: torch.Tensor, occupancy: torch.Tensor, grid: BevGrid
) -> tuple[torch.Tensor, torch.Tensor]:
    """(T,) occupancy at each point's cell (0 outside the grid) and the (T,) in-grid mask."""
    traj = traj.cpu()
    rows, cols = grid.cell_truncated(traj[:, 1], -traj[:, 0])
    inside = (rows >= 0) & (rows < grid.shape[0]) & (cols >= 0) & (cols < grid.shape[1])
    hit = torch.zeros(traj.shape[0], dtype=torch.bool)
    steps = torch.arange(traj.shape[0])
    hit[inside] = occupancy.cpu().bool()[steps[inside], rows[inside], cols[inside]]
    return hit, inside


@dataclass(frozen=True, slots=True)
class PlanningScores:
    """Per-step means over samples (T,) of L2 [m], obj_col and obj_box_col."""

    l2: torch.Tensor
    obj_col: torch.Tensor
    obj_box_col: torch.Tensor
    step_seconds: float = 0.5

    def at(self, seconds: float) -> dict[str, float]:
        """Mean of each per-step score over the steps within ``seconds`` (ST-P3 ``plan_*_ks``)."""
        n = round(seconds / self.step_seconds)
        if not 0 < n <= self.l2.numel():
            raise DataError(
                f"horizon {seconds} s needs {n} steps of {self.step_seconds} s, the metric holds "
                f"{self.l2.numel()}"
            )
        return {
            "L2": float(self.l2[:n].mean()),
            "obj_col": float(self.obj_col[:n].mean()),
            "obj_box_col": float(self.obj_box_col[:n].mean()),
        }

    def horizons(self, seconds: Sequence[float] = (1.0, 2.0, 3.0)) -> dict[str, float]:
        """Flat ``plan_<score>_<k>s`` dictionary over several horizons."""
        return {f"plan_{key}_{s:g}s": value for s in seconds for key, value in self.at(s).items()}


class PlanningMetric:
    """Accumulating planning L2 and collision counts over (B, T, 2+) trajectories."""

    def __init__(
        self, n_future: int = 6, grid: BevGrid | None = None, ego: EgoBox | None = None
    ) -> None:
        self.n_future = n_future
        self.grid = grid if grid is not None else BevGrid()
        self.ego = ego if ego is not None else EgoBox()
        self.footprint = ego_footprint_cells(self.grid, self.ego)
        self.reset()

    def reset(self) -> None:
        """Zero the accumulated sums."""
        self.l2_sum = torch.zeros(self.n_future, dtype=torch.float64)
        self.obj_col_sum = torch.zeros(self.n_future, dtype=torch.float64)
        self.obj_box_col_sum = torch.zeros(self.n_future, dtype=torch.float64)
        self.total = 0

    def update(self, trajs: torch.Tensor, gt_trajs: torch.Tensor, occupancy: torch.Tensor) -> None:
        """Add a batch: ``trajs``, ``gt_trajs`` (B, T, 2+) and gt ``occupancy`` (B, T, H, W)."""
        b, t = trajs.shape[:2]
        if trajs.shape != gt_trajs.shape or t != self.n_future:
            raise DataError(
                f"planning metric wants (B, {self.n_future}, 2+) trajectories of equal shape, got "
                f"{tuple(trajs.shape)} and {tuple(gt_trajs.shape)}"
            )
        if tuple(occupancy.shape) != (b, t, *self.grid.shape):
            raise DataError(
                f"occupancy {tuple(occupancy.shape)} does not match (B, T, H, W) = "
                f"{(b, t, *self.grid.shape)} of the trajectories and the BEV grid"
            )
        pred, gt = trajs[..., :2].detach().cpu(), gt_trajs[..., :2].detach().cpu()
        self.l2_sum += torch.sqrt(((pred - gt) ** 2).sum(dim=-1)).double().sum(dim=0)
        for i in range(b):
            free = ~box_collisions(gt[i], occupancy[i], self.footprint, self.grid)
            hit, inside = point_collisions(pred[i], occupancy[i], self.grid)
            self.obj_col_sum += (hit & inside & free).double()
            box = box_collisions(pred[i], occupancy[i], self.footprint, self.grid)
            self.obj_box_col_sum += (box & free).double()
        self.total += b

    def compute(self) -> PlanningScores:
        """Per-step sums divided by the number of samples seen."""
        if self.total == 0:
            raise DataError("planning metric has seen no samples; call update() first")
        return PlanningScores(
            l2=(self.l2_sum / self.total).float(),
            obj_col=(self.obj_col_sum / self.total).float(),
            obj_box_col=(self.obj_box_col_sum / self.total).float(),
        )
