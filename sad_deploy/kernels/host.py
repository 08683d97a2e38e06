"""Host kernels, implemented with the torch model's own functions so arithmetic is identical.

BEVSplat calls ``liftsplat.frustum_to_ego`` and ``liftsplat.splat_sequence`` (with discount 0,
so it returns the per-frame voxel sums; ``0 * y + x == x``), TemporalFusion repeats the model's
``fused = fused * discount + frame`` recursion from a zero start, EgoPoseChannels calls
``liftsplat.egomotion_channels``, TrajectoryCost builds (and caches) the model's
``cost.CostFunction`` and EgoMotionPrior calls ``motion_prior.prior_cost``. Host ops take
steps-1 tensors (held as (1, *shape)). ``splat_grid`` and ``cost_function`` are public: the
ONNX exporter lowers the same model objects.
"""

from __future__ import annotations

import functools

import torch

from sad_deploy.errors import UnsupportedOpError
from sad_deploy.ir.ops_base import Op
from sad_deploy.ir.ops_host import (
    ArgMax,
    BEVSplat,
    EgoMotionPrior,
    EgoPoseChannels,
    OuterProduct,
    Softmax,
    TemporalFusion,
    TrajectoryCost,
    TrajectorySelect,
)
from sad_deploy.kernels.base import Kernel, Params
from sad_deploy.sad import bev_grid
from sad_deploy.sad import cost as sad_cost
from sad_deploy.sad.config import LiftConfig
from sad_deploy.sad.geometry import bev_parameters
from sad_deploy.sad.liftsplat import egomotion_channels, frustum_to_ego, splat_sequence
from sad_deploy.sad.motion_prior import PriorMode, prior_cost

Inputs = tuple[torch.Tensor, ...]


def _softmax(op: Softmax, inputs: Inputs, params: Params) -> torch.Tensor:
    return inputs[0].softmax(dim=op.axis + 1)


def _argmax(op: ArgMax, inputs: Inputs, params: Params) -> torch.Tensor:
    return inputs[0].argmax(dim=op.axis + 1)


def _outer(op: OuterProduct, inputs: Inputs, params: Params) -> torch.Tensor:
    """y[.., i, j, ..] = a[.., i, ..] * b[.., j, ..] (the model's prob * feature, commuted)."""
    a, b = inputs
    return a.unsqueeze(op.axis + 2) * b.unsqueeze(op.axis + 1)


@functools.lru_cache(maxsize=64)
def splat_grid(op: BEVSplat) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The model's (resolution, start, dimension) tensors for the op's bounds (cached)."""
    lift = LiftConfig(x_bound=op.x_bound, y_bound=op.y_bound, z_bound=op.z_bound)
    return bev_parameters(lift)


def _bev_splat(op: BEVSplat, inputs: Inputs, params: Params) -> torch.Tensor:
    feats, intrinsics, extrinsics, egomotion = (x[0] for x in inputs)
    grid = splat_grid(op)
    if int(grid[2][2]) != 1:
        raise UnsupportedOpError(
            f"BEVSplat with {int(grid[2][2])} z cells: the model's splat_sequence only "
            "supports one z cell; set z_bound to a single cell"
        )
    b, s, n = egomotion.shape[0], op.n_frames, op.n_cams
    d, h, w = feats.shape[2:]
    geometry = frustum_to_ego(
        params[op.frustum], intrinsics.reshape(b * s, n, 3, 3), extrinsics.reshape(b * s, n, 4, 4)
    )
    # (B*S*N, C, D, H, W) -> the model's lifted layout (B, S, N, D, H, W, C).
    lifted = feats.permute(0, 2, 3, 4, 1).reshape(b, s, n, d, h, w, feats.shape[1])
    bev = splat_sequence(lifted, geometry.view(b, s, n, d, h, w, 3), egomotion, grid, 0.0)
    return bev.unsqueeze(0)


def _temporal_fusion(op: TemporalFusion, inputs: Inputs, params: Params) -> torch.Tensor:
    """y_0 = x_0, y_s = y_{s-1} * discount + x_s, from a zero state as the model does."""
    x = inputs[0][0].movedim(op.axis, 0)
    fused = torch.zeros_like(x[0])
    out = []
    for frame in x:
        fused = fused * op.discount + frame
        out.append(fused)
    return torch.stack(out).movedim(0, op.axis).unsqueeze(0).contiguous()


def _ego_pose(op: EgoPoseChannels, inputs: Inputs, params: Params) -> torch.Tensor:
    bev, ego = inputs[0][0], inputs[1][0]
    channels = egomotion_channels(ego, (bev.shape[-2], bev.shape[-1]))
    return torch.cat([bev, channels], dim=-3).unsqueeze(0)


@functools.lru_cache(maxsize=16)
def cost_function(op: TrajectoryCost) -> sad_cost.CostFunction:
    """The model's ``CostFunction`` the op evaluates (cached; its buffers are the cost maps)."""
    if op.dt != sad_cost.DT:
        raise UnsupportedOpError(
            f"TrajectoryCost dt={op.dt}: the model's cost terms use a fixed dt of "
            f"{sad_cost.DT} s; resample the trajectories to {sad_cost.DT} s steps"
        )
    weights = sad_cost.CostWeights(
        safety=op.safety,
        lambda_=op.safety_lambda,
        headway=op.headway,
        lrdivider=op.lrdivider,
        comfort=op.comfort,
        progress=op.progress,
        volume=op.volume,
        rule=op.rule,
    )
    grid = bev_grid.BevGrid(op.x_bound, op.y_bound)
    ego = bev_grid.EgoBox(length=op.ego_length, width=op.ego_width)
    return sad_cost.CostFunction(grid, ego, weights)


def _mask(p: torch.Tensor, strict: bool) -> torch.Tensor:
    """``cost.binary_map``'s threshold on a class-1 probability, as a (B, 1, X, Y) map.

    Idempotent, so inputs that were already thresholded pass unchanged.
    """
    drop = p <= 0.5 if strict else p < 0.5
    return p.masked_fill(drop, 0).unsqueeze(1)


def _trajectory_cost(op: TrajectoryCost, inputs: Inputs, params: Params) -> torch.Tensor:
    """C_fc + sum_t C_fo of the model's CostFunction (the planner's selection total)."""
    trajs, volume, occupancy, divider, drivable, target = (x[0] for x in inputs)
    fn = cost_function(op)
    cost_fc, cost_fo = fn(
        volume, trajs, occupancy, _mask(divider, True), _mask(drivable, False), target
    )
    return (cost_fc + cost_fo.sum(dim=-1)).unsqueeze(0)


def _ego_motion_prior(op: EgoMotionPrior, inputs: Inputs, params: Params) -> torch.Tensor:
    """The model's ``motion_prior.prior_cost`` (the planner's prior term, bitwise)."""
    trajs, ego = inputs[0][0], inputs[1][0]
    mode: PriorMode = "cv" if op.mode == "cv" else "ctrv"  # inference checked the name
    return prior_cost(trajs, ego, op.weight, mode).unsqueeze(0)


def _trajectory_select(op: TrajectorySelect, inputs: Inputs, params: Params) -> torch.Tensor:
    trajs, cost = inputs[0][0], inputs[1][0]
    best = cost.argmin(dim=-1)  # first minimum on ties, as the op specifies
    return trajs[torch.arange(trajs.shape[0]), best].unsqueeze(0)


KERNELS: dict[type[Op], Kernel] = {
    Softmax: _softmax,
    ArgMax: _argmax,
    OuterProduct: _outer,
    BEVSplat: _bev_splat,
    TemporalFusion: _temporal_fusion,
    EgoPoseChannels: _ego_pose,
    TrajectoryCost: _trajectory_cost,
    EgoMotionPrior: _ego_motion_prior,
    TrajectorySelect: _trajectory_select,
}
