"""The BEV grid from the LIFT bounds, shared by the model, the data pipeline and the metrics.

Cell (i, j) has its centre at ``first_centre + (i, j) * step``: i along x (forward, rows), j
along y (left, columns), as the official ``gen_dx_bx`` lays it out (``bx`` = first centre,
``dx`` = step). Points go to cells by one of three conventions, each a method named after it
because a reference computes it that way and the labels / costs must match it bit for bit:
truncation toward zero (the official cost and metric code, ``.long()``), round half up (the
synthetic labels) and float32 ``np.round`` from the lower edge (the official nuScenes
rasteriser). The model's cost terms truncate on their own float32 ``dx`` / ``bx`` buffers
(checkpoint state, see `sad_deploy.sad.cost.GridTerm`), which equal this grid's values.

The module also holds the ego box and its footprint on the grid (used by the planner's cost and
the planning metric), and the one even-odd scanline rule every polygon rasteriser builds on:
`polygon_cells` (skimage.draw.polygon's rule, re-implemented) and the nuScenes labels'
``cv2.fillPoly`` (`sad_deploy.data.nuscenes_raster.fill_polygon`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from sad_deploy.errors import ConfigError
from sad_deploy.sad.config import Bound


@dataclass(frozen=True, slots=True, kw_only=True)
class EgoBox:
    """Ego footprint in metres: length along the forward axis, width across it, and how far the
    box's centre sits ahead of the trajectory point (the official 0.5 m).

    Keyword-only: sources name the two sides in either order (the official config's EGO.WIDTH
    then EGO.HEIGHT, the planner's ego_length then ego_width), and a swapped pair would still
    build a valid, wrong box.
    """

    length: float = 4.084
    width: float = 1.85
    rear_offset: float = 0.5


def _cell_count(name: str, bound: Bound) -> int:
    """Cells of a ``[lower, upper, step]`` bound; refuses bounds that do not split evenly.

    The model sizes its BEV tensors with the official ``int()`` truncation of
    (upper - lower) / step; a quotient just below a whole number (1e-6 off, e.g. 2.4 / 0.1)
    would truncate to one cell fewer than rounding gives, so it is refused rather than guessed.
    """
    lo, hi, step = bound
    n = (hi - lo) / step if step > 0 else 0.0
    if step <= 0 or n < 1 or abs(n - round(n)) > 1e-6:
        raise ConfigError(
            f"BEV {name}={[lo, hi, step]} does not split into whole cells; "
            "use [lower, upper, step] with step > 0 dividing upper - lower"
        )
    if int(n) != round(n):
        raise ConfigError(
            f"BEV {name}={[lo, hi, step]} does not split into whole cells in floating point: "
            f"(upper - lower) / step = {n!r} truncates to {int(n)} cells, not {round(n)}; "
            "pick bounds whose quotient is exact (a step of 0.25, 0.5 or 1.0 always is)"
        )
    return int(n)


@dataclass(frozen=True, slots=True)
class BevGrid:
    """BEV grid from the LIFT bounds (lower, upper, step) in metres; defaults are the paper's."""

    x_bound: Bound = (-50.0, 50.0, 0.5)
    y_bound: Bound = (-50.0, 50.0, 0.5)
    nx: int = field(init=False)
    ny: int = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "nx", _cell_count("x_bound", self.x_bound))
        object.__setattr__(self, "ny", _cell_count("y_bound", self.y_bound))

    @property
    def shape(self) -> tuple[int, int]:
        """(nx, ny): rows along x, columns along y."""
        return (self.nx, self.ny)

    @property
    def step(self) -> tuple[float, float]:
        """Cell size (x, y) in metres (the official ``dx``)."""
        return (self.x_bound[2], self.y_bound[2])

    @property
    def first_centre(self) -> tuple[float, float]:
        """Centre (x, y) of cell (0, 0), lower + step / 2 (the official ``bx``)."""
        return (
            self.x_bound[0] + self.x_bound[2] / 2.0,
            self.y_bound[0] + self.y_bound[2] / 2.0,
        )

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """Cell-centre coordinates (xs (nx,), ys (ny,)) in metres."""
        (x0, y0), (dx, dy) = self.first_centre, self.step
        return x0 + dx * np.arange(self.nx), y0 + dy * np.arange(self.ny)

    def cell_round_half_up(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cell (i, j) whose centre is nearest, ties up: i = floor((x - x0) / dx + 1/2).

        The synthetic labels' convention (no bounds check); they have no official code to
        follow, and rounding keeps a box centred on a cell in that cell.
        """
        (x0, y0), (dx, dy) = self.first_centre, self.step
        i = np.floor((np.asarray(x) - x0) / dx + 0.5).astype(np.int64)
        j = np.floor((np.asarray(y) - y0) / dy + 0.5).astype(np.int64)
        return i, j

    def cell_truncated(
        self, fwd: torch.Tensor, left: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Cell (row, col) truncated toward zero, i = long((x - x0) / dx) (no bounds check).

        The official planning metric's ``.long()`` in the points' dtype: -0.6 cells still lands
        in row 0, which the collision counts (and so the published numbers) depend on.
        """
        bx = torch.tensor(self.first_centre, dtype=fwd.dtype, device=fwd.device)
        dx = torch.tensor(self.step, dtype=fwd.dtype, device=fwd.device)
        return ((fwd - bx[0]) / dx[0]).long(), ((left - bx[1]) / dx[1]).long()

    def nuscenes_pixels(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) metres (x, y) -> (N, 2) int32 (col = y index, row = x index), the fill's order.

        The official nuScenes rasteriser: float32 ``bx`` and ``dx``, the half cell added back
        (so the division starts at the lower edge) and ``np.round``, which breaks ties to even.
        """
        lower = np.asarray((self.x_bound[0], self.y_bound[0]), np.float32)
        step = np.asarray(self.step, np.float32)
        centre0 = lower + step / 2
        idx = np.round((xy - centre0 + step / 2) / step)
        return idx.astype(np.int32)[:, ::-1].copy()


def even_odd_crossings(
    r: np.ndarray, c: np.ndarray, r_to: np.ndarray, c_to: np.ndarray, rows: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Where the scanlines at ``rows`` cross the edges (r, c) -> (r_to, c_to), each (E,).

    Returns ``hits`` (E, R): the edge spans the row half-open, min(r) <= row < max(r), so a
    vertex shared by two edges counts once and a horizontal edge never; and the crossing
    columns (E, R), c + (row - r) (c_to - c) / (r_to - r), meaningful only where hit. The
    even-odd rule counts hits on one side of a point. Each crossing is computed from its edge's
    first end, so a caller that matches a reference bit for bit passes the edges that way round.
    """
    r, c, r_to, c_to = (np.asarray(v)[:, None] for v in (r, c, r_to, c_to))
    y = np.asarray(rows)[None, :]
    hits = ((r <= y) & (y < r_to)) | ((r_to <= y) & (y < r))
    rise = np.where(r_to != r, r_to - r, 1.0)  # a horizontal edge is never hit: no 0 / 0
    return hits, (c_to - c) * (y - r) / rise + c


def polygon_cells(r: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Integer cells (row, col) inside the polygon with vertices (r, c), in row-major order.

    skimage.draw.polygon's even-odd rule in float64: cell (y, x) flips at edge (i, i - 1) when
    the edge spans row y half-open and x < its crossing (computed from vertex i).
    The order matters: the headway cost sums float occupancies over the cells in this order.
    """
    r0, r1 = int(max(0, r.min())), math.ceil(r.max())
    c0, c1 = int(max(0, c.min())), math.ceil(c.max())
    rows = np.arange(r0, r1 + 1, dtype=np.float64)
    cols = np.arange(c0, c1 + 1, dtype=np.float64)
    hits, crossing = even_odd_crossings(r, c, np.roll(r, 1), np.roll(c, 1), rows)
    left_of = hits[:, :, None] & (cols[None, None, :] < crossing[:, :, None])
    inside = np.logical_xor.reduce(left_of, axis=0)
    cells_r, cells_c = np.nonzero(inside)
    return np.stack([cells_r + r0, cells_c + c0], axis=-1).astype(np.int64)


def box_cells(
    grid: BevGrid, ego: EgoBox, margin: float = 0.0, precision: type[np.floating] = np.float32
) -> np.ndarray:
    """Cell offsets (P, 2) of the ego box grown by ``margin`` metres (official get_origin_points).

    The box spans [-L/2 + rear_offset - m, L/2 + rear_offset + m] forward and +-(W/2 + m)
    sideways; corners go to cells with bx / dx in ``precision``: float32 as the planner's cost
    buffers, float64 as the planning metric's Python floats.
    """
    half_l, half_w = ego.length / 2.0, ego.width / 2.0
    back, front = -half_l + ego.rear_offset - margin, half_l + ego.rear_offset + margin
    corners = np.array(
        [
            [back, half_w + margin],
            [front, half_w + margin],
            [front, -half_w - margin],
            [back, -half_w - margin],
        ]
    )
    bx = np.array(grid.first_centre, dtype=precision)
    dx = np.array(grid.step, dtype=precision)
    cells = (corners - bx) / dx
    return polygon_cells(r=cells[:, 0], c=cells[:, 1])
