"""The ST-P3 trajectory cost that SAD's planner minimises, term by term.

Trajectories arrive as (B, N, T, 2) points (x lateral, y forward) at 0.5 s steps and are first
mirrored, x -> -x. Per time step (C_fo) and per trajectory (C_fc):

    C_fo = clamp(safety) + clamp(headway) + clamp(lrdivider) + clamp(costvolume) + clamp(rule)
    C_fc = clamp(comfort) + clamp_{[-100, 100]}(progress)            (other clamps: [0, 100])

    safety    = w_s * (O(tau_t, 0) + O(tau_t, lambda) * v_t)     O = occupancy summed over the
    headway   = w_h * O_drivable(tau_t + (0, 10 m), 0)           ego box's cells at tau_t
    lrdivider = w_d * (1 - d_t)^2 if d_t <= 1 m else 0           d_t: distance to the nearest
    costvolume= w_v * clamp(C_t, 0, 1000)[cell(tau_t)]           lane-divider cell (p > 0.5)
    rule      = 5 * O_non-drivable(tau_t, 0)
    comfort   = w_c * (relu(max|a_lat| - 3)^2 + relu(max|a_lon| - 3)^2 + relu(max|jerk| - 1)^2)
    progress  = w_p * (||tau_T - target||^2 [if sum(target) >= 0.5] - max_t y_t)

Every term uses the official float32 op order (the planner's argmin is sensitive to the last bit).
Two deliberate differences, both value-preserving: the lane-divider distance comes from a windowed
search over the BEV grid instead of an (N, T, n_divider_cells, 2) tensor (same float32 distances,
so the cost is bitwise equal), and the progress target test is per sample (the official code sums
the targets of the whole batch, which only matters for B > 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from sad_deploy.errors import CheckpointError, DataError
from sad_deploy.sad.bev_grid import BevGrid, EgoBox, box_cells

DT = 0.5  # seconds between trajectory points


@dataclass(frozen=True)
class CostWeights:
    """Weights of the cost terms (Planning.yml values; the rule weight is hard-coded upstream)."""

    safety: float = 1.0
    lambda_: float = 1.0
    headway: float = 1.0
    lrdivider: float = 10.0
    comfort: float = 0.1
    progress: float = 0.5
    volume: float = 100.0
    rule: float = 5.0


def binary_map(hd: torch.Tensor, strict: bool) -> torch.Tensor:
    """(B, 2, H, W) logits -> p = softmax(dim=1)[:, 1], zeroed where p <= 0.5 (strict) / < 0.5."""
    if hd.ndim != 4 or hd.shape[1] not in (1, 2):
        raise DataError(
            f"cost-function map must be (B, 1 or 2, H, W) [probability or logits], got "
            f"{tuple(hd.shape)}; pass hd_map[:, 0:2] or hd_map[:, 2:4]"
        )
    if hd.shape[1] == 1:
        return hd[:, 0]
    p = torch.softmax(hd, dim=1)[:, 1]
    drop = p <= 0.5 if strict else p < 0.5
    return p.masked_fill(drop, 0)


def _check_geometry(term: nn.Module, _incompatible: object) -> None:
    """After a checkpoint load: the dx / bx buffers must still describe the term's grid."""
    if not isinstance(term, GridTerm):
        return
    grid = term.grid
    want = [torch.tensor(v, dtype=torch.float32).tolist() for v in (grid.step, grid.first_centre)]
    if [term.dx.tolist(), term.bx.tolist()] != want:
        raise CheckpointError(
            f"cost-function buffers dx={term.dx.tolist()} bx={term.bx.tolist()} disagree with "
            f"the BEV bounds the model was built with (dx={want[0]}, bx={want[1]}); "
            "build the model with the checkpoint's LIFT.X_BOUND / Y_BOUND"
        )


class GridTerm(nn.Module):
    """A cost term on the BEV grid; holds the official ``dx`` / ``bx`` geometry buffers."""

    dx: torch.Tensor
    bx: torch.Tensor

    def __init__(self, grid: BevGrid) -> None:
        super().__init__()
        self.grid = grid
        self.register_buffer("dx", torch.tensor(grid.step, dtype=torch.float32))
        self.register_buffer("bx", torch.tensor(grid.first_centre, dtype=torch.float32))
        self.register_load_state_dict_post_hook(_check_geometry)

    def discretize(self, trajs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Cell (row, col) of each point: row from y, col from x, truncated and clamped."""
        xx, yy = trajs[..., 0], trajs[..., 1]
        yi = ((yy - self.bx[0]) / self.dx[0]).long().clamp(0, self.grid.nx - 1)
        xi = ((xx - self.bx[1]) / self.dx[1]).long().clamp(0, self.grid.ny - 1)
        return yi, xi

    def sample_map(self, trajs: torch.Tensor, maps: torch.Tensor) -> torch.Tensor:
        """maps (B, T, H, W) read at the discretized points -> (B, N, T)."""
        b, _, t, _ = trajs.shape
        yi, xi = self.discretize(trajs)
        ii = torch.arange(b, device=trajs.device)[:, None, None]
        ti = torch.arange(t, device=trajs.device)[None, None, :]
        return maps[ii, ti, yi, xi]


class BoxTerm(GridTerm):
    """A term that sums a (B, T, H, W) map over the ego box's cells placed at each point."""

    def __init__(self, grid: BevGrid, ego: EgoBox, margins: tuple[float, ...] = (0.0,)) -> None:
        super().__init__(grid)
        for k, margin in enumerate(margins):
            cells = box_cells(grid, ego, margin)
            self.register_buffer(f"box{k}", torch.from_numpy(cells), persistent=False)

    def box_sum(
        self,
        occupancy: torch.Tensor,
        trajs: torch.Tensor,
        box: int = 0,
        weight: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """weight * sum_{cells c of box} occupancy[b, t, c + cell(tau)] -> (B, N, T).

        Summed in box-cell order; ``weight`` defaults to ones (official compute_area), which
        also turns integer counts of a bool map into float32.
        """
        cells: torch.Tensor = getattr(self, f"box{box}")
        b, n, t, _ = trajs.shape
        pts = trajs.reshape(b, n, t, 1, 2) / self.dx
        pts = pts[..., [1, 0]] + cells
        rr = pts[..., 0].long().clamp(0, self.grid.nx - 1)
        cc = pts[..., 1].long().clamp(0, self.grid.ny - 1)
        ii = torch.arange(b, device=trajs.device)[:, None, None, None]
        ti = torch.arange(t, device=trajs.device)[None, None, :, None]
        if weight is None:
            weight = torch.ones((b, n, t), device=occupancy.device)
        return occupancy[ii, ti, rr, cc].sum(dim=-1) * weight


def speed(trajs: torch.Tensor) -> torch.Tensor:
    """|tau_t - tau_{t-1}| / dt with tau_{-1} = 0 -> (B, N, T)."""
    step = torch.cat([trajs[:, :, :1], trajs[:, :, 1:] - trajs[:, :, :-1]], dim=2)
    return torch.sqrt((step**2).sum(dim=-1)) / DT


def rate(x: torch.Tensor) -> torch.Tensor:
    """(x_t - x_{t-1}) / dt over the last axis with the first entry 0 (official zero-fill)."""
    return torch.cat([torch.zeros_like(x[..., :1]), (x[..., 1:] - x[..., :-1]) / DT], dim=-1)


class SafetyCost(BoxTerm):
    """Occupancy under the ego box, plus under the enlarged box times the speed."""

    w: torch.Tensor

    def __init__(self, grid: BevGrid, ego: EgoBox, weights: CostWeights) -> None:
        # int(lambda / dx): the margin in cells, then used in metres (inherited ST-P3 quirk).
        margin = float(int(torch.tensor(weights.lambda_) / torch.tensor(grid.step[0])))
        super().__init__(grid, ego, (0.0, margin))
        self.register_buffer("w", torch.tensor([1.0, 1.0]))
        self.factor = weights.safety

    def forward(self, trajs: torch.Tensor, occupancy: torch.Tensor) -> torch.Tensor:
        near = self.box_sum(occupancy, trajs, 0)
        wide = self.box_sum(occupancy, trajs, 1, speed(trajs))
        return (near * self.w[0] + wide * self.w[1]) * self.factor


class HeadwayCost(BoxTerm):
    """Occupancy inside the drivable area under the ego box shifted 10 m ahead."""

    def __init__(self, grid: BevGrid, ego: EgoBox, weights: CostWeights) -> None:
        super().__init__(grid, ego)
        self.distance = 10.0
        self.factor = weights.headway

    def forward(
        self, trajs: torch.Tensor, occupancy: torch.Tensor, drivable_area: torch.Tensor
    ) -> torch.Tensor:
        drivable = binary_map(drivable_area, strict=False)
        b, _, t, _ = trajs.shape
        _, h, w = drivable.shape
        masked = occupancy * drivable.view(b, 1, h, w).expand(b, t, h, w)
        ahead = trajs.clone()
        ahead[..., 1] = ahead[..., 1] + self.distance
        return self.box_sum(masked, ahead) * self.factor


class LaneDividerCost(GridTerm):
    """(1 - d)^2 for the distance d <= 1 m from each point's cell to the nearest divider cell."""

    def __init__(self, grid: BevGrid, weights: CostWeights) -> None:
        super().__init__(grid)
        self.distance = 1.0
        self.factor = weights.lrdivider
        # Window half-widths (cells) that contain every cell within `distance` of the centre.
        self.reach = (
            math.ceil(self.distance / grid.step[1]) + 1,
            math.ceil(self.distance / grid.step[0]) + 1,
        )

    def nearest_distance(self, divider: torch.Tensor) -> torch.Tensor:
        """(B, H, W) divider map -> per-cell distance to the nearest non-zero cell in the window.

        Each offset's distance is sqrt(((dr, dc) * (dx_1, dx_0))^2 summed), the same float32
        expression the official code evaluates per divider cell, so the minimum is bitwise equal;
        cells with no divider within reach get +inf (their cost is 0 either way).
        """
        ry, rx = self.reach
        dr = torch.arange(-ry, ry + 1, device=divider.device)
        dc = torch.arange(-rx, rx + 1, device=divider.device)
        offsets = torch.stack(torch.meshgrid(dr, dc, indexing="ij"), dim=-1).view(-1, 2)
        offset_dist = torch.sqrt(((offsets * self.dx.flip(0)) ** 2).sum(dim=-1))
        present = (divider != 0).to(torch.float32).unsqueeze(1)
        windows = F.unfold(F.pad(present, (rx, rx, ry, ry)), (2 * ry + 1, 2 * rx + 1))
        inf = torch.tensor(math.inf, device=divider.device)
        dist = torch.where(windows > 0, offset_dist[None, :, None], inf).amin(dim=1)
        return dist.view(divider.shape)

    def forward(self, trajs: torch.Tensor, lane_divider: torch.Tensor) -> torch.Tensor:
        divider = binary_map(lane_divider, strict=True)
        nearest = self.nearest_distance(divider)
        yi, xi = self.discretize(trajs)
        ii = torch.arange(trajs.shape[0], device=trajs.device)[:, None, None]
        d = nearest[ii, yi, xi]
        cost = torch.where(d > self.distance, 0.0, (self.distance - d) ** 2)
        return cost * self.factor


class ComfortCost(GridTerm):
    """Squared excess of peak lateral / longitudinal acceleration and jerk over their limits."""

    def __init__(self, grid: BevGrid, weights: CostWeights) -> None:
        super().__init__(grid)
        self.lat_acc, self.lon_acc, self.jerk = 3.0, 3.0, 1.0
        self.factor = weights.comfort

    def forward(self, trajs: torch.Tensor) -> torch.Tensor:
        first = trajs[:, :, :1]
        step = torch.cat([first, trajs[:, :, 1:] - trajs[:, :, :-1]], dim=2) / DT
        lat = rate(step[..., 0]).abs().max(dim=-1).values
        lon = rate(step[..., 1]).abs().max(dim=-1).values
        acc = rate(speed(trajs))
        jerk = torch.cat([torch.zeros_like(acc[..., :1]), rate(acc[..., 1:])], dim=-1)
        jerk = jerk.abs().max(dim=-1).values
        lat = torch.clamp(lat.abs() - self.lat_acc, 0, 30) ** 2
        lon = torch.clamp(lon.abs() - self.lon_acc, 0, 30) ** 2
        jerk = torch.clamp(jerk.abs() - self.jerk, 0, 20) ** 2
        return (lat + lon + jerk) * self.factor


class ProgressCost(GridTerm):
    """Minus the furthest forward point, plus the squared end-point miss of a non-zero target."""

    def __init__(self, grid: BevGrid, weights: CostWeights) -> None:
        super().__init__(grid)
        self.factor = weights.progress

    def forward(self, trajs: torch.Tensor, target_points: torch.Tensor) -> torch.Tensor:
        furthest = trajs[..., 1].max(dim=-1).values
        miss = ((trajs[:, :, -1] - target_points.unsqueeze(1)) ** 2).sum(dim=-1)
        use_target = ~(target_points.sum(dim=-1) < 0.5)[:, None]
        return (torch.where(use_target, miss, 0.0) - furthest) * self.factor


class RuleCost(BoxTerm):
    """Ego-box cells outside the drivable area."""

    def __init__(self, grid: BevGrid, ego: EgoBox, weights: CostWeights) -> None:
        super().__init__(grid, ego)
        self.factor = weights.rule

    def forward(self, trajs: torch.Tensor, drivable_area: torch.Tensor) -> torch.Tensor:
        drivable = binary_map(drivable_area, strict=False)
        b, _, t, _ = trajs.shape
        _, h, w = drivable.shape
        danger = torch.logical_not(drivable).float().view(b, 1, h, w).expand(b, t, h, w)
        return self.box_sum(danger, trajs) * self.factor


class CostVolumeCost(GridTerm):
    """The learned cost volume, clamped to [0, 1000], at each point's cell."""

    def __init__(self, grid: BevGrid, weights: CostWeights) -> None:
        super().__init__(grid)
        self.factor = weights.volume

    def forward(self, trajs: torch.Tensor, cost_volume: torch.Tensor) -> torch.Tensor:
        return self.sample_map(trajs, torch.clamp(cost_volume, 0, 1000)) * self.factor


class CostFunction(nn.Module):
    """All terms; module names reproduce the official ``planning.cost_function.*`` keys."""

    def __init__(self, grid: BevGrid, ego: EgoBox, weights: CostWeights) -> None:
        super().__init__()
        self.safetycost = SafetyCost(grid, ego, weights)
        self.headwaycost = HeadwayCost(grid, ego, weights)
        self.lrdividercost = LaneDividerCost(grid, weights)
        self.comfortcost = ComfortCost(grid, weights)
        self.progresscost = ProgressCost(grid, weights)
        self.rulecost = RuleCost(grid, ego, weights)
        self.costvolume = CostVolumeCost(grid, weights)

    def forward(
        self,
        cost_volume: torch.Tensor,
        trajs: torch.Tensor,
        semantic_pred: torch.Tensor,
        lane_divider: torch.Tensor,
        drivable_area: torch.Tensor,
        target_points: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Trajectories (B, N, T, 2) -> (cost_fc (B, N), cost_fo (B, N, T))."""
        trajs = trajs * torch.tensor([-1.0, 1.0], device=trajs.device)
        safety = torch.clamp(self.safetycost(trajs, semantic_pred), 0, 100)
        headway = torch.clamp(self.headwaycost(trajs, semantic_pred, drivable_area), 0, 100)
        divider = torch.clamp(self.lrdividercost(trajs, lane_divider), 0, 100)
        comfort = torch.clamp(self.comfortcost(trajs), 0, 100)
        progress = torch.clamp(self.progresscost(trajs, target_points), -100, 100)
        rule = torch.clamp(self.rulecost(trajs, drivable_area), 0, 100)
        volume = torch.clamp(self.costvolume(trajs, cost_volume), 0, 100)
        cost_fo = safety + headway + divider + volume + rule
        cost_fc = comfort + progress
        return cost_fc, cost_fo
