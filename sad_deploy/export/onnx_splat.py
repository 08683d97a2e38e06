"""ONNX lowering of BEVSplat (lift-splat voxel pooling) in standard ops.

The interpreter's kernel (``kernels.host``) runs the model's ``frustum_to_ego`` and
``splat_sequence``; this lowering repeats their float32 arithmetic step by step, so that each
point lands in the kernel's voxel and the voxel sums round as the kernel's do:

* K^-1 by Gauss-Jordan elimination with partial pivoting and true division. On pinhole
  intrinsics (zero skew, last row 0 0 1) every factor but the last column's is 0, leaving
  (1/fx, -cx/fx, 1/fy, -cy/fy), the bits torch.inverse (MKL) returns; a general matrix gets a
  float-accurate inverse that may differ from MKL's in the last bit.
* 3x3 products summed over k in order with one rounding per product and per sum, as torch's
  small-matrix bmm kernel computes them.
* Ego rotations from cos/sin evaluated in float64 and rounded to float32 (torch's float
  cos/sin, SLEEF, are within 1 ulp of that; onnxruntime's float Cos/Sin differ from torch's
  more often).
* Cells: (p - origin) / step truncated to int64. Points outside the grid get a sentinel voxel
  past the last one, so they sort after every kept point and drop out of the kept sums.
* Voxel sums by the model's cumsum trick: points sorted by voxel (TopK, index order within a
  voxel), a running sum in float64 rounded to float32 (torch's CPU cumsum accumulates float in
  double), and voxel v's sum = csum[v's last point] - csum[the last point before v] in float32,
  gathered at the cumulative voxel counts. torch's unstable argsort may order a voxel's points
  differently, which moves only the float64 running sum's last bits.
"""

from __future__ import annotations

import numpy as np

from sad_deploy.errors import ExportError
from sad_deploy.export.onnx_emit import OnnxEmitter, onnx_dtype
from sad_deploy.ir.graph import Node
from sad_deploy.ir.ops_host import BEVSplat
from sad_deploy.ir.tensor import TensorMeta, to_numpy
from sad_deploy.kernels.host import splat_grid

F32 = "float32"


def _slice(em: OnnxEmitter, x: str, start: int, stop: int, axis: int) -> str:
    return em.emit("Slice", [x, em.ints([start]), em.ints([stop]), em.ints([axis])])


def _pick(em: OnnxEmitter, x: str, index: int, axis: int) -> str:
    """x[..., index, ...] with ``axis`` dropped."""
    return em.emit("Gather", [x, em.const(np.array(index, np.int64), "index")], axis=axis)


def _sum_in_order(em: OnnxEmitter, terms: list[str]) -> str:
    """((t0 + t1) + t2) ...: the sequential float sum of torch's small bmm kernel."""
    total = terms[0]
    for term in terms[1:]:
        total = em.emit("Add", [total, term])
    return total


def _matmul(em: OnnxEmitter, a: str, b: str) -> str:
    """(..., 3, 3) @ (..., 3, 3) as sum_k a[:, k] b[k, :] in k order."""
    terms = [
        em.emit("Mul", [_slice(em, a, k, k + 1, -1), _slice(em, b, k, k + 1, -2)]) for k in range(3)
    ]
    return _sum_in_order(em, terms)


def _apply(em: OnnxEmitter, rot: str, p: str) -> str:
    """rot (..., 3, 3) times points p (..., 3), broadcast: sum_k rot[..., :, k] p[..., k]."""
    terms = [em.emit("Mul", [_pick(em, rot, k, -1), _slice(em, p, k, k + 1, -1)]) for k in range(3)]
    return _sum_in_order(em, terms)


def _inverse(em: OnnxEmitter, k: str, m: int) -> str:
    """(m, 3, 3) -> K^-1 by Gauss-Jordan on [K | I] with partial pivoting (first maximum).

    Column j: swap the pivot row up, row_i -= (a_ij / a_jj) row_j for i != j; finally each row
    of the right half is divided by its diagonal entry.
    """
    aug = em.emit("Concat", [k, em.const(np.broadcast_to(np.eye(3, dtype=F32), (m, 3, 3)))], axis=2)
    rows = em.const(np.arange(3, dtype=np.int64).reshape(1, 3), "rows")
    zero = em.scalar(0.0, F32)
    for j in range(3):
        below = _slice(em, em.emit("Abs", [_pick(em, aug, j, 2)]), j, 3, 1)
        jj = em.const(np.array(j, np.int64), "j")
        pivot = em.emit("Add", [em.emit("ArgMax", [below], axis=1, keepdims=1), jj])
        other = em.emit("Where", [em.emit("Equal", [rows, pivot]), jj, rows])
        perm = em.emit("Where", [em.emit("Equal", [rows, jj]), pivot, other])  # swap j, pivot
        index = em.emit("Expand", [em.emit("Unsqueeze", [perm, em.ints([2])]), em.ints([m, 3, 6])])
        aug = em.emit("GatherElements", [aug, index], axis=1)
        row = _slice(em, aug, j, j + 1, 1)
        factors = em.emit("Div", [_slice(em, aug, j, j + 1, 2), _slice(em, row, j, j + 1, 2)])
        own = em.const((np.arange(3) == j).reshape(1, 3, 1), "own")
        factors = em.emit("Where", [own, zero, factors])  # the pivot row stays as it is
        aug = em.emit("Sub", [aug, em.emit("Mul", [factors, row])])
    flat = em.reshape(aug, [m, 18])
    diag = em.emit("Gather", [flat, em.const(np.array([[0], [7], [14]], np.int64))], axis=1)
    return em.emit("Div", [_slice(em, aug, 3, 6, 2), diag])


def _camera_points(em: OnnxEmitter, op: BEVSplat) -> str:
    """The frustum's (u d, v d, d) per point (D, H, W, 3): constant, as frustum_to_ego makes it."""
    f = to_numpy(em.graph.param(op.frustum)).astype(np.float32)
    return em.const(np.concatenate([f[..., :2] * f[..., 2:3], f[..., 2:3]], -1), "points")


def _frustum_to_ego(em: OnnxEmitter, op: BEVSplat, intr: str, extr: str, m: int) -> str:
    """Ego-frame points R K^-1 (u d, v d, d) + t of every camera: (m, D, H, W, 3)."""
    ext = em.reshape(extr, [m, 4, 4])
    rot = em.emit("Slice", [ext, em.ints([0, 0]), em.ints([3, 3]), em.ints([1, 2])])
    trans = em.emit("Slice", [ext, em.ints([0, 3]), em.ints([3, 4]), em.ints([1, 2])])
    cam = _matmul(em, rot, _inverse(em, em.reshape(intr, [m, 3, 3]), m))
    geo = _apply(em, em.reshape(cam, [m, 1, 1, 1, 3, 3]), _camera_points(em, op))
    return em.emit("Add", [geo, em.reshape(trans, [m, 1, 1, 1, 3])])


def _pose(em: OnnxEmitter, ego: str, b: int, s: int) -> tuple[str, str]:
    """geometry.pose_vec2mat: (B, S, 6) -> rotation Rx Ry Rz (B, S, 3, 3), translation (B, S, 3)."""
    angles = em.emit("Cast", [_slice(em, ego, 3, 6, -1)], to=onnx_dtype("float64"))
    cos, sin = (
        em.emit("Cast", [em.emit(fn, [angles])], to=onnx_dtype(F32)) for fn in ("Cos", "Sin")
    )
    c = [_pick(em, cos, i, -1) for i in range(3)]
    si = [_pick(em, sin, i, -1) for i in range(3)]
    ns = [em.emit("Neg", [v]) for v in si]
    zero, one = (em.emit("Expand", [em.scalar(v, F32), em.ints([b, s])]) for v in (0.0, 1.0))

    def matrix(entries: list[str]) -> str:
        flat = [em.emit("Unsqueeze", [e, em.ints([-1])]) for e in entries]
        return em.reshape(em.emit("Concat", flat, axis=-1), [b, s, 3, 3])

    rz = matrix([c[2], ns[2], zero, si[2], c[2], zero, zero, zero, one])
    ry = matrix([c[1], zero, si[1], zero, one, zero, ns[1], zero, c[1]])
    rx = matrix([one, zero, zero, zero, c[0], ns[0], zero, si[0], c[0]])
    return _matmul(em, _matmul(em, rx, ry), rz), _slice(em, ego, 0, 3, -1)


def _warp(em: OnnxEmitter, geo: str, ego: str, b: int, s: int) -> str:
    """Frame f's points through the ego motions f..S-2 into the present: (B, S, P, 3)."""
    if s == 1:
        return geo
    rot, trans = _pose(em, ego, b, s)
    axis = em.ints([2])
    for t in range(s - 1):
        r = em.emit("Unsqueeze", [_slice(em, rot, t, t + 1, 1), axis])
        shift = em.emit("Unsqueeze", [_slice(em, trans, t, t + 1, 1), axis])
        warped = em.emit("Add", [_apply(em, r, _slice(em, geo, 0, t + 1, 1)), shift])
        geo = em.emit("Concat", [warped, _slice(em, geo, t + 1, s, 1)], axis=1)
    return geo


def _ranks(em: OnnxEmitter, cells: str, dims: tuple[int, int, int]) -> str:
    """Voxel rank x (ny nz) + y nz + z of each cell (..., 3); nx ny nz for points outside."""
    nx, ny, nz = dims
    int64 = onnx_dtype("int64")
    inside = em.emit(
        "And",
        [
            em.emit("GreaterOrEqual", [cells, em.ints([0, 0, 0])]),
            em.emit("Less", [cells, em.ints([nx, ny, nz])]),
        ],
    )
    all_in = em.emit("ReduceMin", [em.emit("Cast", [inside], to=int64), em.ints([-1])], keepdims=0)
    weighted = em.emit("Mul", [cells, em.ints([ny * nz, nz, 1])])
    rank = em.emit("ReduceSum", [weighted, em.ints([-1])], keepdims=0)
    keep = em.emit("Cast", [all_in], to=onnx_dtype("bool"))
    return em.emit("Where", [keep, rank, em.const(np.array(nx * ny * nz, np.int64), "outside")])


def _voxel_sums(
    em: OnnxEmitter, points: str, ranks: str, shape: tuple[int, int, int], v: int
) -> str:
    """Per-frame voxel sums (F, V, C) of points (F, P, C) at ranks (F, P) (V = outside)."""
    f, p, c = shape
    _, order = em.emit_multi("TopK", [ranks, em.ints([p])], 2, axis=-1, largest=0, sorted=1)
    ordered = em.emit(
        "GatherND", [points, em.emit("Unsqueeze", [order, em.ints([-1])])], batch_dims=1
    )
    running = em.emit(
        "CumSum", [em.emit("Cast", [ordered], to=onnx_dtype("float64")), em.ints([1])]
    )
    csum = em.emit("Cast", [running], to=onnx_dtype(F32))
    start = em.emit("Expand", [em.scalar(0.0, F32), em.ints([f, 1, c])])
    csum = em.emit("Concat", [start, csum], axis=1)  # csum[i] = sum of the first i points
    zeros = em.emit("Expand", [em.const(np.array(0, np.int64)), em.ints([f, v + 1])])
    ones = em.emit("Expand", [em.const(np.array(1, np.int64)), em.ints([f, p])])
    counts = em.emit("ScatterElements", [zeros, ranks, ones], axis=1, reduction="add")
    counts = _slice(em, counts, 0, v, 1)  # the outside voxel goes
    end = em.emit("CumSum", [counts, em.ints([1])])
    begin = em.emit("Sub", [end, counts])

    def at(index: str) -> str:
        return em.emit(
            "GatherND", [csum, em.emit("Unsqueeze", [index, em.ints([-1])])], batch_dims=1
        )

    sums = em.emit("Sub", [at(end), at(begin)])
    filled = em.emit("Unsqueeze", [em.emit("Greater", [counts, em.ints([0])]), em.ints([-1])])
    return em.emit("Where", [filled, sums, em.scalar(0.0, F32)])


def bev_splat(
    em: OnnxEmitter, node: Node, ins: tuple[str, ...], metas: tuple[TensorMeta, ...]
) -> str:
    """Lift-splat of (features, intrinsics, extrinsics, egomotion) -> (1, B, S, C, X, Y)."""
    op = node.op
    assert isinstance(op, BEVSplat)
    bsn, c, d, h, w = metas[0].shape
    b, s, n = metas[3].shape[0], op.n_frames, op.n_cams
    resolution, start, dimension = splat_grid(op)
    nx, ny, nz = (int(v) for v in dimension)
    if nz != 1 or metas[0].dtype != F32:
        raise ExportError(
            f"BEVSplat with {nz} z cells on {metas[0].dtype} features has no ONNX lowering "
            "(the model splats one float32 z cell); set z_bound to a single cell"
        )
    feats, intr, extr, ego = (em.emit("Squeeze", [x, em.ints([0])]) for x in ins)
    geo = em.reshape(_frustum_to_ego(em, op, intr, extr, bsn), [b, s, n * d * h * w, 3])
    geo = _warp(em, geo, ego, b, s)
    origin = em.const((start - resolution / 2.0).numpy(), "origin")  # the model's float32 maths
    scaled = em.emit("Div", [em.emit("Sub", [geo, origin]), em.const(resolution.numpy(), "step")])
    cells = em.emit("Cast", [scaled], to=onnx_dtype("int64"))  # truncates, as .long() does
    ranks = em.reshape(_ranks(em, cells, (nx, ny, nz)), [b * s, n * d * h * w])
    points = em.emit("Transpose", [feats], perm=[0, 2, 3, 4, 1])  # the model's lifted layout
    points = em.reshape(points, [b * s, n * d * h * w, c])
    grid = _voxel_sums(em, points, ranks, (b * s, n * d * h * w, c), nx * ny * nz)
    grid = em.emit("Transpose", [em.reshape(grid, [b * s, nx, ny, c])], perm=[0, 3, 1, 2])
    return em.reshape(grid, [1, b, s, c, nx, ny])
