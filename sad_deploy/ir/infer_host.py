"""Shape/kind inference of host ops (all real except OuterProduct of two spike maps)."""

from __future__ import annotations

from sad_deploy.ir.infer_util import (
    InferFn,
    Metas,
    Params,
    arity,
    axis_in,
    fail,
    kind_if,
    param_shape,
    rank,
)
from sad_deploy.ir.ops_base import Bound, Op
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
from sad_deploy.ir.tensor import TensorMeta


def _expect(op: Op, what: str, meta: TensorMeta, shape: tuple[int | None, ...]) -> None:
    """Check a host-op operand shape; None matches any size."""
    ok = meta.ndim == len(shape) and all(
        s is None or s == d for s, d in zip(shape, meta.shape, strict=True)
    )
    if not ok:
        want = ["*" if s is None else s for s in shape]
        fail(
            f"{op.type_name} {what} has shape {list(meta.shape)}, expected {want}",
            f"check the layout documented on {op.type_name}",
        )


def _untimed(op: Op, inputs: Metas) -> None:
    if any(m.steps != 1 for m in inputs):
        fail(
            f"{op.type_name} got timed inputs (steps {[m.steps for m in inputs]})",
            "host ops take steps-1 tensors; use TimeToAxis or MeanT first",
        )


def _trajectories(op: Op, trajs: TensorMeta, points: int | None = 2) -> tuple[int, ...]:
    """(B, M, T, K) of a candidate-trajectory input; K must be ``points`` unless None."""
    rank(op, trajs, (4,), "trajectories")
    b, m, t, k = trajs.shape
    _expect(op, "trajectories", trajs, (b, m, t, k if points is None else points))
    return b, m, t, k


def _cells(op: Op, bound: Bound, field: str) -> int:
    low, high, step = bound
    cells = round((high - low) / step) if step > 0 else 0
    if cells < 1:
        fail(f"{op.type_name}.{field}={bound} gives no cells", "use (low, high, step), high > low")
    return int(cells)


def _softmax(op: Softmax, inputs: Metas, params: Params) -> TensorMeta:
    arity(op, inputs, 1)
    axis_in(op, op.axis, inputs[0].ndim)
    return inputs[0].evolve(kind="real")


def _argmax(op: ArgMax, inputs: Metas, params: Params) -> TensorMeta:
    arity(op, inputs, 1)
    (x,) = inputs
    axis_in(op, op.axis, x.ndim)
    return x.evolve(shape=x.shape[: op.axis] + x.shape[op.axis + 1 :], dtype="int64", kind="real")


def _outer(op: OuterProduct, inputs: Metas, params: Params) -> TensorMeta:
    arity(op, inputs, 2)
    a, b = inputs
    axis_in(op, op.axis, a.ndim)
    drop_a = a.shape[: op.axis] + a.shape[op.axis + 1 :]
    drop_b = b.shape[: op.axis] + b.shape[op.axis + 1 :]
    if a.ndim != b.ndim or drop_a != drop_b or a.steps != b.steps or a.dtype != b.dtype:
        fail(
            f"OuterProduct operands {list(a.shape)} and {list(b.shape)} differ off axis {op.axis}",
            "both need the same rank, steps, dtype and sizes except on the product axis",
        )
    shape = (*a.shape[: op.axis + 1], b.shape[op.axis], *a.shape[op.axis + 1 :])
    return a.evolve(shape=shape, kind=kind_if(a.is_spike and b.is_spike))


def _bev_splat(op: BEVSplat, inputs: Metas, params: Params) -> TensorMeta:
    arity(op, inputs, 4)
    _untimed(op, inputs)
    feats, intr, extr, ego = inputs
    rank(op, feats, (5,), "features")
    bsn, c, d, h, w = feats.shape
    per_sample = op.n_frames * op.n_cams
    if op.n_frames < 1 or op.n_cams < 1 or bsn % per_sample:
        fail(
            f"BEVSplat features have {bsn} images, not a multiple of n_frames x n_cams = "
            f"{op.n_frames} x {op.n_cams}",
            "set n_frames/n_cams to the packed (B*S*N) layout",
        )
    b, s, n = bsn // per_sample, op.n_frames, op.n_cams
    _expect(op, "intrinsics", intr, (b, s, n, 3, 3))
    _expect(op, "extrinsics", extr, (b, s, n, 4, 4))
    _expect(op, "egomotion", ego, (b, s, 6))
    frustum = param_shape(op, "frustum", params)
    if frustum != (d, h, w, 3):
        fail(
            f"BEVSplat frustum {op.frustum!r} has shape {list(frustum)}, expected {[d, h, w, 3]}",
            "the frustum must match the features' depth and image grid",
        )
    nx, ny, nz = (
        _cells(op, op.x_bound, "x_bound"),
        _cells(op, op.y_bound, "y_bound"),
        _cells(op, op.z_bound, "z_bound"),
    )
    return TensorMeta((b, s, c * nz, nx, ny), feats.dtype, "real", 1)


def _temporal_fusion(op: TemporalFusion, inputs: Metas, params: Params) -> TensorMeta:
    arity(op, inputs, 1)
    _untimed(op, inputs)
    axis_in(op, op.axis, inputs[0].ndim)
    return inputs[0].evolve(kind="real")


def _ego_pose(op: EgoPoseChannels, inputs: Metas, params: Params) -> TensorMeta:
    arity(op, inputs, 2)
    _untimed(op, inputs)
    bev, ego = inputs
    rank(op, bev, (5,), "bev")
    b, s, c, x, y = bev.shape
    _expect(op, "egomotion", ego, (b, s, 6))
    return bev.evolve(shape=(b, s, c + 6, x, y), kind="real")


def _trajectory_cost(op: TrajectoryCost, inputs: Metas, params: Params) -> TensorMeta:
    arity(op, inputs, 6)
    _untimed(op, inputs)
    trajs, volume, occupancy, divider, drivable, target = inputs
    b, m, t, _ = _trajectories(op, trajs)
    nx, ny = _cells(op, op.x_bound, "x_bound"), _cells(op, op.y_bound, "y_bound")
    _expect(op, "costvolume", volume, (b, t, nx, ny))
    _expect(op, "occupancy", occupancy, (b, t, nx, ny))
    _expect(op, "lane_divider", divider, (b, nx, ny))
    _expect(op, "drivable", drivable, (b, nx, ny))
    _expect(op, "target_point", target, (b, 2))
    return TensorMeta((b, m), volume.dtype, "real", 1)


def _ego_motion_prior(op: EgoMotionPrior, inputs: Metas, params: Params) -> TensorMeta:
    arity(op, inputs, 2)
    _untimed(op, inputs)
    trajs, ego = inputs
    b, m, _, _ = _trajectories(op, trajs)
    rank(op, ego, (3,), "egomotion")
    _expect(op, "egomotion", ego, (b, None, 6))
    if ego.shape[1] < 2:
        fail(
            f"EgoMotionPrior egomotion has {ego.shape[1]} frame(s); the last past step needs 2",
            "pass future_egomotion[:, :S] of a model with time_receptive_field >= 2",
        )
    if op.mode not in op.MODES:
        fail(f"EgoMotionPrior.mode={op.mode!r} is unknown", f"use one of {list(op.MODES)}")
    return TensorMeta((b, m), trajs.dtype, "real", 1)


def _trajectory_select(op: TrajectorySelect, inputs: Metas, params: Params) -> TensorMeta:
    arity(op, inputs, 2)
    _untimed(op, inputs)
    trajs, cost = inputs
    b, m, t, k = _trajectories(op, trajs, points=None)
    _expect(op, "cost", cost, (b, m))
    return TensorMeta((b, t, k), trajs.dtype, "real", 1)


RULES: dict[type[Op], InferFn] = {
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
