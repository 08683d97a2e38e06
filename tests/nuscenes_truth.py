"""Closed-form geometry of the nuScenes fixture: rotations, quaternions and the ego's arc.

Every pose the fixture writes comes from `Truth`, so the loader tests can compare what the
loader reconstructs with the exact values rather than with a second implementation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def rot_z(yaw: float) -> np.ndarray:
    """Rotation about z."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def quat(rot: np.ndarray) -> list[float]:
    """(w, x, y, z) of a proper rotation matrix (trace-positive branch is enough here)."""
    m = rot
    traces = [
        np.trace(m),
        m[0, 0] - m[1, 1] - m[2, 2],
        m[1, 1] - m[0, 0] - m[2, 2],
        m[2, 2] - m[0, 0] - m[1, 1],
    ]
    k = int(np.argmax(traces))
    if k == 0:
        w = np.sqrt(1 + traces[0]) / 2
        q = [
            w,
            (m[2, 1] - m[1, 2]) / (4 * w),
            (m[0, 2] - m[2, 0]) / (4 * w),
            (m[1, 0] - m[0, 1]) / (4 * w),
        ]
    elif k == 1:
        x = np.sqrt(1 + traces[1]) / 2
        q = [
            (m[2, 1] - m[1, 2]) / (4 * x),
            x,
            (m[0, 1] + m[1, 0]) / (4 * x),
            (m[0, 2] + m[2, 0]) / (4 * x),
        ]
    elif k == 2:
        y = np.sqrt(1 + traces[2]) / 2
        q = [
            (m[0, 2] - m[2, 0]) / (4 * y),
            (m[0, 1] + m[1, 0]) / (4 * y),
            y,
            (m[1, 2] + m[2, 1]) / (4 * y),
        ]
    else:
        z = np.sqrt(1 + traces[3]) / 2
        q = [
            (m[1, 0] - m[0, 1]) / (4 * z),
            (m[0, 2] + m[2, 0]) / (4 * z),
            (m[1, 2] + m[2, 1]) / (4 * z),
            z,
        ]
    return [float(v) for v in q]


@dataclass(frozen=True)
class Truth:
    """Closed-form ego motion of the fixture: an arc from (x0, y0) with heading yaw0."""

    speed: float = 5.0
    yaw_rate: float = 0.1
    x0: float = 600.0
    y0: float = 1200.0
    yaw0: float = 0.3
    steering: float = 0.12
    cam_delay_s: tuple[float, ...] = field(default=(0.004, 0.012, 0.020, 0.028, 0.036, 0.044))

    def pose(self, t: float) -> tuple[np.ndarray, float]:
        """World position (3,) and yaw at scene time t (s)."""
        yaw = self.yaw0 + self.yaw_rate * t
        r = self.speed / self.yaw_rate
        pos = np.array(
            [
                self.x0 + r * (np.sin(yaw) - np.sin(self.yaw0)),
                self.y0 - r * (np.cos(yaw) - np.cos(self.yaw0)),
                0.0,
            ]
        )
        return pos, yaw

    def world_from_ego(self, t: float) -> np.ndarray:
        """4x4 ego pose at time t."""
        pos, yaw = self.pose(t)
        out = np.eye(4)
        out[:3, :3], out[:3, 3] = rot_z(yaw), pos
        return out

    def to_world(self, sample: int, local: np.ndarray) -> np.ndarray:
        """(N, 3) points of a sample's ego frame in world coordinates."""
        m = self.world_from_ego(sample * 0.5)
        return local @ m[:3, :3].T + m[:3, 3]
