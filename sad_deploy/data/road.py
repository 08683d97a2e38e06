"""The synthetic scenes' road: a constant-curvature centreline with lanes and sidewalks.

World frame = road frame: the centreline starts at the origin heading +x and bends with a
constant signed curvature ``kappa`` (positive = to the left; 0 = straight). A ground point is
described by its arclength ``s`` along the centreline and its signed lateral offset ``d`` (left
positive).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _sinc_terms(kappa: float, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """sin(k s)/k and (1 - cos(k s))/k, written so that k = 0 is exact (straight road)."""
    along = s * np.sinc(kappa * s / np.pi)
    side = 0.5 * kappa * s**2 * np.sinc(kappa * s / (2.0 * np.pi)) ** 2
    return along, side


@dataclass(frozen=True, slots=True)
class Road:
    """A constant-curvature road: lanes indexed 0 (rightmost) .. n_lanes - 1, sidewalks outside."""

    kappa: float
    n_lanes: int
    lane_width: float
    sidewalk_width: float
    two_way: bool

    @classmethod
    def sample(cls, rng: np.random.Generator, curved_prob: float) -> Road:
        """Random road: 2-4 lanes, radius 60-250 m when curved, one- or two-way."""
        kappa = 0.0
        if rng.random() < curved_prob:
            kappa = float(rng.choice([-1.0, 1.0]) / rng.uniform(60.0, 250.0))
        n_lanes = int(rng.integers(2, 5))
        return cls(kappa, n_lanes, rng.uniform(3.2, 3.8), rng.uniform(2.0, 4.0), rng.random() < 0.6)

    @property
    def half_width(self) -> float:
        """Half the width of the drivable surface."""
        return 0.5 * self.n_lanes * self.lane_width

    def lane_centre(self, lane: int) -> float:
        """Lateral offset of a lane centre."""
        return (lane - 0.5 * (self.n_lanes - 1)) * self.lane_width

    def lane_direction(self, lane: int) -> int:
        """+1 if traffic in the lane drives towards +s, -1 if it is oncoming."""
        return -1 if self.two_way and self.lane_centre(lane) > 1e-6 else 1

    def forward_lanes(self) -> list[int]:
        """Lanes the ego may drive in."""
        return [k for k in range(self.n_lanes) if self.lane_direction(k) == 1]

    def dividers(self) -> tuple[np.ndarray, np.ndarray]:
        """Offsets of the interior lane dividers and whether each separates the two directions."""
        ks = np.arange(1, self.n_lanes)
        offsets = (ks - 0.5 * self.n_lanes) * self.lane_width
        centre = [
            self.lane_direction(k - 1) != self.lane_direction(k) for k in range(1, self.n_lanes)
        ]
        return offsets, np.array(centre, dtype=bool)

    def point(self, s: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World (x, y) of road coordinates (s, d)."""
        along, side = _sinc_terms(self.kappa, np.asarray(s, dtype=np.float64))
        psi = self.kappa * np.asarray(s)
        return along - d * np.sin(psi), side + d * np.cos(psi)

    def heading(self, s: np.ndarray) -> np.ndarray:
        """Tangent direction of the centreline at arclength s."""
        return self.kappa * np.asarray(s, dtype=np.float64)

    def to_road(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Road coordinates (s, d) of world points; exact inverse of `point` for |k s| < pi."""
        if self.kappa == 0.0:
            return np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        k = self.kappa
        vx, vy = x, y - 1.0 / k
        s = np.arctan2(k * vx, -k * vy) / k
        d = 1.0 / k - np.sign(k) * np.hypot(vx, vy)
        return s, d
