"""Handlers of the host-stage leaf modules (``stages``): lift-splat and planning host ops."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from torch import nn

from sad_deploy.ir import (
    Affine,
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
from sad_deploy.tracing import stages
from sad_deploy.tracing.lowering import Call, Lowering
from sad_deploy.tracing.values import Value

Handler = Callable[[Lowering, Call], Any]


def _inputs(lw: Lowering, call: Call) -> list[Value]:
    """Every argument as an untimed value (host ops take steps-1 tensors)."""
    values = [*call.args, *call.kwargs.values()]
    bad = [type(v).__name__ for v in values if not isinstance(v, Value)]
    if bad:
        raise call.unsupported(f"non-tensor arguments {bad}", "pass tensors only")
    return [lw.untimed(v) for v in values]


def _lift(lw: Lowering, call: Call) -> Value:
    """Depth softmax over the D bins, then the outer product with the C features."""
    features, depth = _inputs(lw, call)
    prob = lw.emit(Softmax(axis=1), [depth], f"{call.base}.depth_softmax")
    return lw.emit(OuterProduct(axis=1), [features, prob])


def _splat(lw: Lowering, call: Call) -> Value:
    m: stages.SplatFrames = call.target
    lift = m.cfg.lift
    lifted, intrinsics, extrinsics, egomotion = _inputs(lw, call)
    frustum = lw.param("frustum", m._geometry[0])
    op = BEVSplat(
        frustum=frustum,
        x_bound=tuple(map(float, lift.x_bound)),  # type: ignore[arg-type]
        y_bound=tuple(map(float, lift.y_bound)),  # type: ignore[arg-type]
        z_bound=tuple(map(float, lift.z_bound)),  # type: ignore[arg-type]
        n_frames=intrinsics.meta.shape[1],
        n_cams=intrinsics.meta.shape[2],
    )
    return lw.emit(op, [lifted, intrinsics, extrinsics, egomotion])


def _fusion(lw: Lowering, call: Call) -> Value:
    m: stages.TemporalFusion = call.target
    return lw.emit(TemporalFusion(discount=float(m.discount), axis=1), _inputs(lw, call))


def _ego_pose(lw: Lowering, call: Call) -> Value:
    return lw.emit(EgoPoseChannels(), _inputs(lw, call))


def _cost(lw: Lowering, call: Call) -> Value:
    m: stages.TrajectoryCost = call.target
    p, lift = m.cfg.planning, m.cfg.lift
    c = p.cost
    op = TrajectoryCost(
        safety=float(c.safety),
        headway=float(c.headway),
        lrdivider=float(c.lrdivider),
        comfort=float(c.comfort),
        progress=float(c.progress),
        rule=float(c.rule),
        volume=float(c.volume),
        safety_lambda=float(c.lambda_),
        ego_width=float(p.ego_width),
        ego_length=float(p.ego_length),
        x_bound=tuple(map(float, lift.x_bound)),  # type: ignore[arg-type]
        y_bound=tuple(map(float, lift.y_bound)),  # type: ignore[arg-type]
    )
    return lw.emit(op, _inputs(lw, call))


def _prior(lw: Lowering, call: Call) -> Value:
    m: stages.EgoMotionPrior = call.target
    op = EgoMotionPrior(weight=float(m.prior.weight), mode=str(m.prior.mode))
    return lw.emit(op, _inputs(lw, call))


def _select(lw: Lowering, call: Call) -> tuple[Value, Value]:
    """The cheapest candidate, and its index as argmax(-cost) (first minimum on ties)."""
    trajs, cost = _inputs(lw, call)
    selected = lw.emit(TrajectorySelect(), [trajs, cost])
    negated = lw.emit(Affine(scale=-1.0, offset=0.0), [cost], f"{call.base}.neg_cost")
    index = lw.emit(ArgMax(axis=1), [negated], f"{call.base}.index")
    return selected, index


MODULES: dict[type[nn.Module], Handler] = {
    stages.LiftFeatures: _lift,
    stages.SplatFrames: _splat,
    stages.TemporalFusion: _fusion,
    stages.EgoPoseChannels: _ego_pose,
    stages.TrajectoryCost: _cost,
    stages.EgoMotionPrior: _prior,
    stages.TrajectorySelect: _select,
}
