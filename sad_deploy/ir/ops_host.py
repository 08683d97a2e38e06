"""Host ops: real-valued stages that run on the host or an embedded CPU.

Their arithmetic is counted at E_MAC and the traffic across the host/core boundary is reported.
The fixed layouts below are those of SAD/ST-P3 (B batch, S frames, N cameras, D depth bins,
C channels, X x Y the BEV grid, M candidate trajectories, T future steps).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from sad_deploy.ir.ops_base import Bound, HostOp


@dataclass(frozen=True, slots=True)
class Softmax(HostOp):
    """y_i = exp(x_i - max_j x_j) / sum_j exp(x_j - max_j x_j) along ``axis``."""

    axis: int


@dataclass(frozen=True, slots=True)
class ArgMax(HostOp):
    """Index of the first maximum along ``axis`` (dropped); int64 output."""

    axis: int


@dataclass(frozen=True, slots=True)
class OuterProduct(HostOp):
    """Outer product along ``axis`` of inputs (a, b) that agree on every other axis.

    a (.., A, ..), b (.., B, ..) -> y (.., A, B, ..) with y[.., i, j, ..] = a[.., i, ..] *
    b[.., j, ..]. SAD lifts features with a = feature (N, C, H, W), b = softmax depth
    (N, D, H, W), giving (N, C, D, H, W).
    """

    axis: int = 1


@dataclass(frozen=True, slots=True)
class BEVSplat(HostOp):
    """Lift-splat: frustum geometry, ego warp to the present frame and voxel sum pooling.

    Inputs: features (B*S*N, C, D, H, W), intrinsics (B, S, N, 3, 3), extrinsics
    (B, S, N, 4, 4) sensor->ego, egomotion (B, S, 6). ``frustum`` is a (D, H, W, 3) parameter
    of image points (u, v, d). Per camera point: p = R K^-1 (u d, v d, d) + t, then frame s < S-1
    is warped by the ego motions of frames s..S-2 into the present frame; every point adds its
    C-vector to voxel floor((p - (low - step/2)) / step) (points outside the grid are dropped).
    Output (B, S, C * nz, nx, ny) real, with n = (high - low) / step per bound.
    """

    PARAMS: ClassVar[tuple[str, ...]] = ("frustum",)

    frustum: str
    x_bound: Bound = (-50.0, 50.0, 0.5)
    y_bound: Bound = (-50.0, 50.0, 0.5)
    z_bound: Bound = (-10.0, 10.0, 20.0)
    n_frames: int = 3
    n_cams: int = 6


@dataclass(frozen=True, slots=True)
class TemporalFusion(HostOp):
    """Leaky sum of BEV frames along ``axis``: y_0 = x_0, y_s = discount * y_{s-1} + x_s."""

    discount: float = 0.5
    axis: int = 1


@dataclass(frozen=True, slots=True)
class EgoPoseChannels(HostOp):
    """Append the ego motion as channels: (bev (B, S, C, X, Y), egomotion (B, S, 6)).

    y[:, s] = concat(bev[:, s], broadcast(m_s)) over channels, with m_0 = 0 and
    m_s = egomotion[:, s - 1]: output (B, S, C + 6, X, Y).
    """


@dataclass(frozen=True, slots=True)
class TrajectoryCost(HostOp):
    """The ST-P3 planning cost of M candidate trajectories; output (B, M) real.

    Inputs: trajectories (B, M, T, 2) metric (x lateral, y forward), costvolume (B, T, X, Y),
    occupancy (B, T, X, Y) in {0, 1}, lane_divider (B, X, Y) and drivable (B, X, Y)
    probabilities, target_point (B, 2). Cost = C_fc + sum_t C_fo(t) with
    C_fo = safety + headway + lrdivider + volume + rule (5) terms and C_fc = comfort + progress,
    each weighted by its field and clamped as in ST-P3.
    """

    safety: float = 1.0
    headway: float = 1.0
    lrdivider: float = 10.0
    comfort: float = 0.1
    progress: float = 0.5
    rule: float = 5.0
    volume: float = 100.0
    safety_lambda: float = 1.0
    ego_width: float = 1.85
    ego_length: float = 4.084
    x_bound: Bound = (-50.0, 50.0, 0.5)
    y_bound: Bound = (-50.0, 50.0, 0.5)
    dt: float = 0.5


@dataclass(frozen=True, slots=True)
class TrajectorySelect(HostOp):
    """Pick the cheapest candidate: inputs (trajectories (B, M, T, K), cost (B, M)) -> (B, T, K).

    y[b] = trajectories[b, argmin_m cost[b, m]] (first minimum on ties).
    """


@dataclass(frozen=True, slots=True)
class EgoMotionPrior(HostOp):
    """Distance of M candidates to the extrapolated past ego motion; output (B, M) real.

    Inputs: trajectories (B, M, T, 2) metric (x lateral right, y forward), egomotion (B, S, 6)
    of the past frames (S >= 2; row S-2 is the last past step, row S-1 is not read).
    y[b, m] = weight * sum_t ||traj[b, m, t] - p[b, t]||_2, p the planar extrapolation of the
    last past step: ``mode`` "cv" (straight on at its speed) or "ctrv" (the step repeated,
    constant yaw rate); see ``sad.motion_prior``. A deviation from the official SAD head.
    """

    MODES: ClassVar[tuple[str, ...]] = ("cv", "ctrv")

    weight: float = 1.0
    mode: str = "ctrv"
