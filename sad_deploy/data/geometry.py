"""Rigid-transform helpers shared by the data pipeline and the model.

Pose vectors follow the official SAD/ST-P3 convention: ``(tx, ty, tz, rx, ry, rz)`` with the
rotation composed as ``R = Rx(rx) @ Ry(ry) @ Rz(rz)``, so that

    R[0, 2] = sin(ry),  R[1, 2] = -sin(rx) cos(ry),  R[2, 2] = cos(rx) cos(ry),
    R[0, 1] = -cos(ry) sin(rz),  R[0, 0] = cos(ry) cos(rz).

The ego motion of frame t is ``inverse(pose_{t+1}) @ pose_t`` (ego_t -> ego_{t+1}), written as such
a vector.
"""

from __future__ import annotations

import numpy as np

from sad_deploy.sad.geometry import euler_to_matrix as euler_to_rotation
from sad_deploy.sad.geometry import mat2pose_vec, pose_vec2mat

__all__ = [
    "euler_to_rotation",
    "invert_rigid",
    "mat2pose_vec",
    "planar_pose_matrix",
    "pose_vec2mat",
]


def invert_rigid(matrix: np.ndarray) -> np.ndarray:
    """Inverse of (..., 4, 4) rigid transforms: [R | t]^-1 = [R^T | -R^T t]."""
    out = np.zeros_like(matrix)
    rot_t = np.swapaxes(matrix[..., :3, :3], -1, -2)
    out[..., :3, :3] = rot_t
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rot_t, matrix[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def planar_pose_matrix(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    """The 4x4 transform of a frame at (x, y, z) rotated by ``yaw`` about +z (float64)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array(
        [[c, -s, 0.0, x], [s, c, 0.0, y], [0.0, 0.0, 1.0, z], [0.0, 0.0, 0.0, 1.0]],
        dtype=np.float64,
    )
