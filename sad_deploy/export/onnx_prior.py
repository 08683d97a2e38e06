"""ONNX lowering of EgoMotionPrior, operation by operation as ``sad.motion_prior``.

The elementwise arithmetic follows the model's operand order; the sums (CumSum over the
steps of the CTRV roll-out, ReduceSum over x/y and over the time steps) and the CV step length
(torch's ``norm``) may round differently from torch's kernels, ~1e-7 relative.

Inputs (steps 1, held as (1, *shape)): trajectories (B, M, T, 2), egomotion (B, S, 6).
"""

from __future__ import annotations

import numpy as np

from sad_deploy.export.onnx_emit import OnnxEmitter
from sad_deploy.ir.graph import Node
from sad_deploy.ir.ops_host import EgoMotionPrior
from sad_deploy.ir.tensor import TensorMeta

F32 = "float32"


class _Prior:
    """Emits one EgoMotionPrior for candidates of T steps."""

    def __init__(self, em: OnnxEmitter, steps: int) -> None:
        self.em = em
        self.steps = steps

    def op(self, op_type: str, *inputs: str, **attrs: object) -> str:
        return self.em.emit(op_type, list(inputs), **attrs)

    def pick(self, x: str, index: int, axis: int) -> str:
        """x[..., index, ...] along ``axis`` (dropped)."""
        return self.op("Gather", x, self.em.const(np.array(index, np.int64), "index"), axis=axis)

    def column(self, x: str) -> str:
        """(B,) -> (B, 1)."""
        return self.op("Unsqueeze", x, self.em.ints([1]))

    def arange(self, start: float) -> str:
        """(1, T) float32 row start, start + 1, ..."""
        row = np.arange(self.steps, dtype=np.float32)[None, :] + np.float32(start)
        return self.em.const(row, "steps")

    def last_step(self, ego: str, frames: int) -> tuple[str, str, str]:
        """``motion_prior._last_step``: the step's planar translation (sx, sy) and yaw phi."""
        last = self.pick(ego, frames - 2, axis=1)
        tx, ty, rz = (self.pick(last, i, axis=-1) for i in (0, 1, 5))
        phi = self.op("Neg", rz)
        cos, sin = self.op("Cos", phi), self.op("Sin", phi)
        sx = self.op("Neg", self.op("Sub", self.op("Mul", cos, tx), self.op("Mul", sin, ty)))
        sy = self.op("Neg", self.op("Add", self.op("Mul", sin, tx), self.op("Mul", cos, ty)))
        return sx, sy, phi

    def cv(self, sx: str, sy: str) -> tuple[str, str]:
        """(forward, left) (B, T): k |s| straight ahead, k = 1..T."""
        length = self.op("Sqrt", self.op("Add", self.op("Mul", sx, sx), self.op("Mul", sy, sy)))
        forward = self.op("Mul", self.arange(1.0), self.column(length))
        return forward, self.op("Mul", forward, self.em.scalar(0.0, F32))

    def ctrv(self, sx: str, sy: str, phi: str) -> tuple[str, str]:
        """(forward, left) (B, T): cumulative sums of the step turned by j * phi, j = 0..T-1."""
        angle = self.op("Mul", self.arange(0.0), self.column(phi))
        cos, sin = self.op("Cos", angle), self.op("Sin", angle)
        sx, sy = self.column(sx), self.column(sy)
        dx = self.op("Sub", self.op("Mul", cos, sx), self.op("Mul", sin, sy))
        dy = self.op("Add", self.op("Mul", sin, sx), self.op("Mul", cos, sy))
        axis = self.em.const(np.array(1, np.int64), "axis")
        return self.op("CumSum", dx, axis), self.op("CumSum", dy, axis)

    def cost(self, trajs: str, forward: str, left: str, weight: float) -> str:
        """weight * sum_t ||traj - (-left, forward)|| -> (B, M)."""
        last = self.em.ints([-1])
        px, py = (self.op("Unsqueeze", v, last) for v in (self.op("Neg", left), forward))
        points = self.op("Unsqueeze", self.op("Concat", px, py, axis=-1), self.em.ints([1]))
        diff = self.op("Sub", trajs, points)
        distance = self.op(
            "Sqrt", self.op("ReduceSum", self.op("Mul", diff, diff), last, keepdims=0)
        )
        total = self.op("ReduceSum", distance, last, keepdims=0)
        return self.op("Mul", total, self.em.scalar(weight, F32))


def ego_motion_prior(
    em: OnnxEmitter, node: Node, ins: tuple[str, ...], metas: tuple[TensorMeta, ...]
) -> str:
    """weight * sum_t ||tau_t - p_t|| of the model's prior -> (1, B, M)."""
    op = node.op
    assert isinstance(op, EgoMotionPrior)
    p = _Prior(em, metas[0].shape[2])
    trajs, ego = (em.emit("Squeeze", [v, em.ints([0])]) for v in ins)
    sx, sy, phi = p.last_step(ego, metas[1].shape[1])
    forward, left = p.cv(sx, sy) if op.mode == "cv" else p.ctrv(sx, sy, phi)
    return em.emit("Unsqueeze", [p.cost(trajs, forward, left, op.weight), em.ints([0])])
