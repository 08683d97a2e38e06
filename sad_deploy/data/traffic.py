"""Traffic of the synthetic scenes: vehicles in every lane and pedestrians on the sidewalks.

Every agent keeps its lateral offset on the road and moves along it at constant speed. A vehicle
is kept only if it stays clear of the ego's track and of the vehicles kept before it;
pedestrians stay on the sidewalks, where nothing else drives, so they are not checked.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sad_deploy.data.road import Road
from sad_deploy.sad.bev_grid import EgoBox

VEHICLE, PEDESTRIAN = 0, 1
_CAR_COLOURS = np.array(
    [
        [0.85, 0.85, 0.83],
        [0.12, 0.12, 0.14],
        [0.60, 0.62, 0.65],
        [0.70, 0.10, 0.10],
        [0.12, 0.22, 0.60],
        [0.35, 0.36, 0.38],
        [0.78, 0.70, 0.52],
        [0.15, 0.42, 0.22],
    ]
)
_EGO = EgoBox()  # the ego's own footprint, kept clear of traffic


@dataclass(frozen=True, slots=True)
class Agents:
    """Boxes that move with the scene: vehicles and pedestrians."""

    kind: np.ndarray  # (K,) VEHICLE or PEDESTRIAN
    size: np.ndarray  # (K, 3) length, width, height
    colour: np.ndarray  # (K, 3) RGB in [0, 1]
    poses: np.ndarray  # (T + 1, K, 3) world x, y, yaw per simulated frame

    def __len__(self) -> int:
        return int(self.kind.shape[0])


@dataclass(frozen=True, slots=True)
class _Track:
    """An agent that keeps its lateral offset and moves along s at constant speed."""

    kind: int
    size: tuple[float, float, float]
    colour: np.ndarray
    s0: float
    speed: float
    d: float
    yaw_offset: float


def _clear_of(
    track: _Track, others: list[tuple[np.ndarray, float, float, float]], times: np.ndarray
) -> bool:
    """True if the track keeps a margin from every (s(t), d, length, width) footprint."""
    s = track.s0 + track.speed * times
    for s_other, d_other, length, width in others:
        near_s = np.abs(s - s_other) < 0.5 * (track.size[0] + length) + 2.0
        near_d = np.abs(track.d - d_other) < 0.5 * (track.size[1] + width) + 0.3
        if np.any(near_s & near_d):
            return False
    return True


def _vehicle(rng: np.random.Generator, road: Road, lane: int, ego_speed: float) -> _Track:
    direction = road.lane_direction(lane)
    if rng.random() < 0.85:
        size = (rng.uniform(3.9, 4.9), rng.uniform(1.75, 2.0), rng.uniform(1.45, 1.8))
    else:
        size = (rng.uniform(6.0, 10.0), rng.uniform(2.3, 2.6), rng.uniform(2.6, 3.4))
    # Traffic with the ego keeps a similar speed so that few candidates are rejected.
    speed = rng.uniform(2.0, 13.0) if direction < 0 else max(0.0, ego_speed + rng.uniform(-2, 2))
    colour = np.clip(
        _CAR_COLOURS[rng.integers(len(_CAR_COLOURS))] + rng.uniform(-0.05, 0.05, 3), 0, 1
    )
    yaw = 0.0 if direction > 0 else np.pi
    return _Track(
        VEHICLE, size, colour, rng.uniform(-60, 110), direction * speed, road.lane_centre(lane), yaw
    )


def _pedestrian(rng: np.random.Generator, road: Road, side: float) -> _Track:
    size = (rng.uniform(0.5, 0.8), rng.uniform(0.5, 0.7), rng.uniform(1.55, 1.9))
    d = side * (road.half_width + rng.uniform(0.4, road.sidewalk_width - 0.4))
    speed = rng.uniform(0.5, 1.6) * rng.choice([-1.0, 1.0]) if rng.random() < 0.8 else 0.0
    yaw = (0.0 if speed >= 0 else np.pi) if speed != 0 else rng.uniform(-np.pi, np.pi)
    colour = rng.uniform(0.15, 0.9, 3)
    return _Track(PEDESTRIAN, size, colour, rng.uniform(-60, 110), speed, d, yaw)


def sample_agents(
    rng: np.random.Generator,
    road: Road,
    times: np.ndarray,
    ego_sd: np.ndarray,
    vehicle_density: float,
    pedestrian_density: float,
) -> Agents:
    """Vehicles in every lane and pedestrians on both sidewalks, none overlapping the ego."""
    span = 1.7  # hundreds of metres of road over which agents are spread
    ego_speed = float(np.mean(np.diff(ego_sd[:, 0]) / np.diff(times)))
    footprints: list[tuple[np.ndarray, float, float, float]] = [
        (ego_sd[:, 0], float(d), _EGO.length, _EGO.width) for d in np.unique(ego_sd[:, 1].round(3))
    ]
    tracks: list[_Track] = []
    for lane in range(road.n_lanes):
        for _ in range(rng.poisson(vehicle_density * span)):
            track = _vehicle(rng, road, lane, ego_speed)
            if _clear_of(track, footprints, times):
                tracks.append(track)
                footprints.append((track.s0 + track.speed * times, track.d, *track.size[:2]))
    for side in (-1.0, 1.0):
        tracks.extend(
            _pedestrian(rng, road, side) for _ in range(rng.poisson(pedestrian_density * span))
        )
    return _agents_from_tracks(road, tracks, times)


def _agents_from_tracks(road: Road, tracks: list[_Track], times: np.ndarray) -> Agents:
    if not tracks:
        return Agents(
            np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((len(times), 0, 3))
        )
    s = (
        np.array([t.s0 for t in tracks])[None, :]
        + np.array([t.speed for t in tracks])[None, :] * times[:, None]
    )
    d = np.broadcast_to(np.array([t.d for t in tracks]), s.shape)
    x, y = road.point(s, d)
    yaw = road.heading(s) + np.array([t.yaw_offset for t in tracks])[None, :]
    return Agents(
        kind=np.array([t.kind for t in tracks], dtype=np.int64),
        size=np.array([t.size for t in tracks], dtype=np.float64),
        colour=np.stack([t.colour for t in tracks]),
        poses=np.stack([x, y, yaw], axis=-1),
    )
