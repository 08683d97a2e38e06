"""The shared BEV grid: validation of the bounds and its three point-to-cell conventions."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sad_deploy.errors import ConfigError
from sad_deploy.ir.ops_host import TrajectoryCost
from sad_deploy.kernels.host import cost_function
from sad_deploy.sad.bev_grid import BevGrid


def test_layout_follows_the_bounds() -> None:
    grid = BevGrid((-50.0, 50.0, 0.5), (-20.0, 20.0, 0.4))
    assert grid.shape == (200, 100) and grid.step == (0.5, 0.4)
    assert grid.first_centre == (-49.75, -19.8)
    xs, ys = grid.cell_centres()
    assert xs[0] == -49.75 and xs[-1] == 49.75 and len(ys) == 100
    assert BevGrid() == BevGrid((-50.0, 50.0, 0.5), (-50.0, 50.0, 0.5))


def test_bounds_that_are_not_whole_cells_are_refused_by_name() -> None:
    with pytest.raises(ConfigError, match=r"x_bound.*whole cells"):
        BevGrid((-24.0, 24.0, 0.7), (-24.0, 24.0, 1.0))
    with pytest.raises(ConfigError, match="y_bound"):
        BevGrid((-24.0, 24.0, 1.0), (-24.0, 24.0, 0.0))
    # 2.4 / 0.1 = 23.999999999999996: the model's int() would drop a cell that rounding keeps.
    with pytest.raises(ConfigError, match="truncates to 23 cells, not 24"):
        BevGrid((-1.2, 1.2, 0.1), (-1.2, 1.2, 0.1))
    with pytest.raises(ConfigError, match="x_bound"):  # the model's cost refuses it too
        cost_function(TrajectoryCost(x_bound=(-24.0, 24.0, 5.0)))


def test_the_three_cell_conventions_differ_where_documented() -> None:
    grid = BevGrid((-2.0, 2.0, 1.0), (-2.0, 2.0, 1.0))  # cell centres -1.5, -0.5, 0.5, 1.5
    # x = -1.0 is the edge between cells 0 and 1; x = -2.2 is 0.7 cells before cell 0's centre.
    x = np.array([-1.0, -2.2, 0.9])
    i, _ = grid.cell_round_half_up(x, np.zeros(3))
    assert i.tolist() == [1, -1, 2]
    rows, _ = grid.cell_truncated(torch.from_numpy(x), torch.zeros(3, dtype=torch.float64))
    assert rows.tolist() == [0, 0, 2]  # toward zero: -0.7 cells stays in row 0
    # nuScenes: index = round((p - lower) / step), ties to even; returned as (col = y, row = x).
    pix = grid.nuscenes_pixels(np.array([[-1.5, -0.5], [0.5, 1.0]], np.float32))
    assert pix.dtype == np.int32 and pix.tolist() == [[2, 0], [3, 2]]
