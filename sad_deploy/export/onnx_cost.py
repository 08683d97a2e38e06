"""ONNX lowering of the ST-P3 TrajectoryCost, term by term as ``sad.cost.CostFunction``.

Every term is gathers at truncated cell indices plus elementwise float32 arithmetic in the
model's operand order, so it is bitwise the model's except for two float sums whose order
torch's reduction kernel chooses: the headway box sum over the ego-box cells (of masked
probabilities; the other box sums add whole numbers, exact in any order) and the final
sum over time steps. Those are ReduceSum here, equal up to float rounding (~1e-7 relative).

Inputs (steps 1, held as (1, *shape)): trajectories (B, M, T, 2), costvolume (B, T, X, Y),
occupancy (B, T, X, Y), lane divider and drivable probabilities (B, X, Y), target (B, 2).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from sad_deploy.export.onnx_emit import OnnxEmitter, onnx_dtype
from sad_deploy.ir.graph import Node
from sad_deploy.ir.ops_host import TrajectoryCost
from sad_deploy.ir.tensor import TensorMeta
from sad_deploy.kernels.host import cost_function
from sad_deploy.sad import cost as sad_cost

F32 = "float32"


class _Cost:
    """Emits one TrajectoryCost: the model's CostFunction (its buffers) and the map shapes."""

    def __init__(self, em: OnnxEmitter, op: TrajectoryCost, trajs: TensorMeta) -> None:
        self.em = em
        self.fn = cost_function(op)
        self.b, self.m, self.t, _ = trajs.shape
        self.nx, self.ny = self.fn.safetycost.grid.nx, self.fn.safetycost.grid.ny

    def f(self, value: float) -> str:
        return self.em.scalar(value, F32)

    def op(self, op_type: str, *inputs: str, **attrs: object) -> str:
        return self.em.emit(op_type, list(inputs), **attrs)

    def last(self, x: str, index: int) -> str:
        """x[..., index] (the last axis dropped)."""
        return self.op("Gather", x, self.em.const(np.array(index, np.int64), "index"), axis=-1)

    def cell(self, v: str, offset: str | None, scale: float, n: int) -> str:
        """((v - offset) / scale).long().clamp(0, n - 1), or (v / scale + offset) for boxes."""
        q = self.op("Div", self.op("Sub", v, offset) if offset else v, self.f(scale))
        return self.clip_index(q, n)

    def clip_index(self, q: str, n: int) -> str:
        i = self.op("Cast", q, to=onnx_dtype("int64"))
        low, high = (self.em.const(np.array(k, np.int64), "bound") for k in (0, n - 1))
        return self.op("Clip", i, low, high)

    def gather(self, flat_map: str, rows: str, cols: str, timed: bool, extra: int = 0) -> str:
        """map[b, (t,) row, col] for index tensors (B, M, T, *extra axes) from a flat map."""
        b = np.arange(self.b).reshape(self.b, 1, 1, *([1] * extra))
        t = np.arange(self.t).reshape(1, 1, self.t, *([1] * extra))
        base = (b * self.t + t if timed else b + 0 * t) * self.nx * self.ny
        row_base = self.op("Mul", rows, self.em.const(np.array(self.ny, np.int64), "ny"))
        index = self.op("Add", self.op("Add", self.em.const(base.astype(np.int64)), row_base), cols)
        return self.op("Gather", flat_map, index, axis=0)

    def flat(self, x: str) -> str:
        return self.em.reshape(x, [-1])

    def box_sum(self, flat_map: str, x: str, y: str, cells: torch.Tensor) -> str:
        """sum over box cells c of map[b, t, y / dx_1 + c_0, x / dx_0 + c_1] -> (B, M, T)."""
        dx = self.fn.safetycost.dx.tolist()
        offsets = cells.to(torch.float32).numpy()
        rows = self._box_axis(y, dx[1], offsets[:, 0], self.nx)
        cols = self._box_axis(x, dx[0], offsets[:, 1], self.ny)
        picked = self.gather(flat_map, rows, cols, timed=True, extra=1)
        return self.op("ReduceSum", picked, self.em.ints([-1]), keepdims=0)

    def _box_axis(self, v: str, scale: float, offsets: np.ndarray, n: int) -> str:
        scaled = self.op("Unsqueeze", self.op("Div", v, self.f(scale)), self.em.ints([-1]))
        return self.clip_index(self.op("Add", scaled, self.em.const(offsets, "cells")), n)

    def clamp(self, x: str, low: float, high: float) -> str:
        return self.op("Clip", x, self.f(low), self.f(high))

    def scaled(self, x: str, factor: float) -> str:
        return x if factor == 1.0 else self.op("Mul", x, self.f(factor))

    def square(self, x: str) -> str:
        return self.op("Mul", x, x)

    def diff(self, x: str, axis: int, size: int) -> str:
        """x[1:] - x[:-1] along ``axis`` (of length ``size``)."""
        ax = self.em.ints([axis])
        tail = self.op("Slice", x, self.em.ints([1]), self.em.ints([size]), ax)
        head = self.op("Slice", x, self.em.ints([0]), self.em.ints([size - 1]), ax)
        return self.op("Sub", tail, head)

    def rate(self, v: str, size: int) -> str:
        """cost.rate: zeros first, then (v_t - v_{t-1}) / dt over the last axis (B, M, size)."""
        zeros = self.em.const(np.zeros((self.b, self.m, 1), np.float32), "zeros")
        step = self.op("Div", self.diff(v, 2, size), self.f(sad_cost.DT))
        return self.op("Concat", zeros, step, axis=2)

    def speed(self, trajs: str) -> str:
        """|tau_t - tau_{t-1}| / dt with tau_{-1} = 0 -> (B, M, T)."""
        step = self.steps(trajs)
        sq = self.square(step)
        return self.op(
            "Div", self.op("Sqrt", self.op("Add", self.last(sq, 0), self.last(sq, 1))),
            self.f(sad_cost.DT),
        )  # fmt: skip

    def steps(self, trajs: str) -> str:
        first = self.op("Slice", trajs, self.em.ints([0]), self.em.ints([1]), self.em.ints([2]))
        return self.op("Concat", first, self.diff(trajs, 2, self.t), axis=2)


def _masks(c: _Cost, divider: str, drivable: str) -> tuple[str, str]:
    """host._mask: divider zeroed where p <= 0.5, drivable where p < 0.5 (B, X, Y)."""
    zero = c.f(0.0)
    div = c.op("Where", c.op("LessOrEqual", divider, c.f(0.5)), zero, divider)
    drv = c.op("Where", c.op("Less", drivable, c.f(0.5)), zero, drivable)
    return div, drv


def _nearest_divider(c: _Cost, divider: str) -> str:
    """LaneDividerCost.nearest_distance: min offset distance to a divider cell in the window."""
    term = c.fn.lrdividercost
    ry, rx = term.reach
    dr, dc = torch.arange(-ry, ry + 1), torch.arange(-rx, rx + 1)
    offsets = torch.stack(torch.meshgrid(dr, dc, indexing="ij"), dim=-1).view(-1, 2)
    dist = torch.sqrt(((offsets * term.dx.flip(0)) ** 2).sum(dim=-1))  # the model's float32
    present = c.op("Cast", c.op("Not", c.op("Equal", divider, c.f(0.0))), to=onnx_dtype(F32))
    pads = c.em.ints([0, ry, rx, 0, ry, rx])
    padded = c.op("Pad", present, pads, c.f(0.0), mode="constant")
    inf, axes = c.f(math.inf), c.em.ints([1, 2])
    options = []
    for k, (r, q) in enumerate(offsets.tolist()):
        start = c.em.ints([r + ry, q + rx])
        window = c.op("Slice", padded, start, c.em.ints([r + ry + c.nx, q + rx + c.ny]), axes)
        hit = c.op("Greater", window, c.f(0.0))
        options.append(c.op("Where", hit, c.f(float(dist[k])), inf))
    return c.op("Min", *options)


def _box(term: torch.nn.Module, k: int = 0) -> torch.Tensor:
    """The (P, 2) ego-box cell offsets ``box<k>`` of a BoxTerm."""
    cells = getattr(term, f"box{k}")
    assert isinstance(cells, torch.Tensor)
    return cells


def _box_terms(c: _Cost, x: str, y: str, trajs: str, occupancy: str, drv: str) -> list[str]:
    """safety, headway and rule: map sums over the ego box at each point -> (B, M, T)."""
    fn, w = c.fn, c.fn.safetycost
    occ = c.flat(c.op("Cast", occupancy, to=onnx_dtype(F32)))
    near = c.box_sum(occ, x, y, _box(w, 0))
    wide = c.op("Mul", c.box_sum(occ, x, y, _box(w, 1)), c.speed(trajs))
    safety = c.scaled(c.op("Add", near, wide), w.factor)  # w = [1, 1]: x * 1 == x
    occ_map = c.op("Cast", occupancy, to=onnx_dtype(F32))
    masked = c.flat(c.op("Mul", occ_map, c.op("Unsqueeze", drv, c.em.ints([1]))))
    ahead = c.op("Add", y, c.f(fn.headwaycost.distance))
    headway = c.box_sum(masked, x, ahead, _box(fn.headwaycost))
    danger = c.op("Cast", c.op("Equal", drv, c.f(0.0)), to=onnx_dtype(F32))
    shape = c.em.ints([c.b, c.t, c.nx, c.ny])
    danger = c.op("Expand", c.op("Unsqueeze", danger, c.em.ints([1])), shape)
    rule = c.box_sum(c.flat(danger), x, y, _box(fn.rulecost))
    return [
        safety,
        c.scaled(headway, fn.headwaycost.factor),
        c.scaled(rule, fn.rulecost.factor),
    ]


def _cell_terms(c: _Cost, x: str, y: str, volume: str, div: str) -> list[str]:
    """lrdivider and costvolume: values read at each point's cell -> (B, M, T)."""
    g = c.fn.lrdividercost
    dx, bx = g.dx.tolist(), g.bx.tolist()
    rows = c.cell(y, c.f(bx[0]), dx[0], c.nx)
    cols = c.cell(x, c.f(bx[1]), dx[1], c.ny)
    d = c.gather(c.flat(_nearest_divider(c, div)), rows, cols, timed=False)
    near = c.square(c.op("Sub", c.f(g.distance), d))
    lane = c.op("Where", c.op("Greater", d, c.f(g.distance)), c.f(0.0), near)
    cv = c.gather(c.flat(c.clamp(volume, 0.0, 1000.0)), rows, cols, timed=True)
    return [c.scaled(lane, g.factor), c.scaled(cv, c.fn.costvolume.factor)]


def _grid_terms(c: _Cost, x: str, y: str, ins: tuple[str, ...]) -> list[str]:
    """safety, headway, lrdivider, volume, rule, each clamped to [0, 100] -> (B, M, T)."""
    trajs, volume, occupancy, divider, drivable = ins[:5]
    div, drv = _masks(c, divider, drivable)
    safety, headway, rule = _box_terms(c, x, y, trajs, occupancy, drv)
    lane, cv = _cell_terms(c, x, y, volume, div)
    return [c.clamp(v, 0.0, 100.0) for v in (safety, headway, lane, cv, rule)]


def _comfort(c: _Cost, trajs: str) -> str:
    """ComfortCost: squared excess of peak lateral/longitudinal acceleration and jerk."""
    term = c.fn.comfortcost
    step = c.op("Div", c.steps(trajs), c.f(sad_cost.DT))

    def peak(v: str) -> str:
        return c.op("ReduceMax", c.op("Abs", v), c.em.ints([-1]), keepdims=0)

    lat = peak(c.rate(c.last(step, 0), c.t))
    lon = peak(c.rate(c.last(step, 1), c.t))
    acc = c.rate(c.speed(trajs), c.t)
    tail = c.op("Slice", acc, c.em.ints([1]), c.em.ints([c.t]), c.em.ints([2]))
    zeros = c.em.const(np.zeros((c.b, c.m, 1), np.float32), "zeros")
    jerk = peak(c.op("Concat", zeros, c.rate(tail, c.t - 1), axis=2))

    def excess(v: str, limit: float, cap: float) -> str:
        return c.square(c.clamp(c.op("Sub", c.op("Abs", v), c.f(limit)), 0.0, cap))

    lat_lon = c.op("Add", excess(lat, term.lat_acc, 30.0), excess(lon, term.lon_acc, 30.0))
    total = c.op("Add", lat_lon, excess(jerk, term.jerk, 20.0))
    return c.clamp(c.scaled(total, term.factor), 0.0, 100.0)


def _progress(c: _Cost, x: str, y: str, target: str) -> str:
    """ProgressCost: squared end-point miss of a non-zero target minus the furthest y."""
    furthest = c.op("ReduceMax", y, c.em.ints([-1]), keepdims=0)
    end = c.em.const(np.array(c.t - 1, np.int64), "end")
    tx, ty = (c.op("Unsqueeze", c.last(target, i), c.em.ints([1])) for i in (0, 1))
    miss = c.op(
        "Add",
        c.square(c.op("Sub", c.op("Gather", x, end, axis=2), tx)),
        c.square(c.op("Sub", c.op("Gather", y, end, axis=2), ty)),
    )
    use = c.op("Not", c.op("Less", c.op("Add", tx, ty), c.f(0.5)))
    progress = c.op("Sub", c.op("Where", use, miss, c.f(0.0)), furthest)
    return c.clamp(c.scaled(progress, c.fn.progresscost.factor), -100.0, 100.0)


def trajectory_cost(
    em: OnnxEmitter, node: Node, ins: tuple[str, ...], metas: tuple[TensorMeta, ...]
) -> str:
    """C_fc + sum_t C_fo of the model's CostFunction -> (1, B, M)."""
    op = node.op
    assert isinstance(op, TrajectoryCost)
    c = _Cost(em, op, metas[0])
    squeezed = tuple(em.emit("Squeeze", [v, em.ints([0])]) for v in ins)
    trajs = c.op("Mul", squeezed[0], em.const(np.array([-1.0, 1.0], np.float32), "mirror"))
    x, y = c.last(trajs, 0), c.last(trajs, 1)
    safety, headway, lane, volume, rule = _grid_terms(c, x, y, (trajs, *squeezed[1:5]))
    fo = c.op("Add", c.op("Add", c.op("Add", c.op("Add", safety, headway), lane), volume), rule)
    fc = c.op("Add", _comfort(c, trajs), _progress(c, x, y, squeezed[5]))
    total = c.op("Add", fc, c.op("ReduceSum", fo, em.ints([-1]), keepdims=0))
    return em.emit("Unsqueeze", [total, em.ints([0])])
