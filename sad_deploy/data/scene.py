"""World model of the synthetic driving scenes: configuration, road, agents and the ego track.

World frame = road frame: the road centreline starts at the origin heading +x and bends with a
constant signed curvature ``kappa`` (positive = to the left; 0 = straight). A ground point is
described by its arclength ``s`` along the centreline and its signed lateral offset ``d`` (left
positive). Frame k of a scene is at time ``(k - (past_frames - 1)) * frame_dt``, so the present
frame is at t = 0; one frame beyond the window is simulated for the last ego motion.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from sad_deploy.data.camera import RIG, ImageGeometry
from sad_deploy.data.render import Look, sample_look
from sad_deploy.errors import ConfigError
from sad_deploy.sad.bev_grid import BevGrid

if TYPE_CHECKING:
    from sad_deploy.sad.config import SADConfig

Bound = tuple[float, float, float]
ALL_CAMERAS: tuple[str, ...] = tuple(spec.name for spec in RIG)


@dataclass(frozen=True, slots=True)
class SceneConfig:
    """Everything that shapes a synthetic sample: image, rig, time window, BEV grid, traffic."""

    image_hw: tuple[int, int] = (64, 128)
    original_hw: tuple[int, int] = (900, 1600)
    resize_scale: float = 0.08
    top_crop: int = 8
    camera_names: tuple[str, ...] = ALL_CAMERAS
    past_frames: int = 3
    future_frames: int = 6
    frame_dt: float = 0.5
    x_bound: Bound = (-24.0, 24.0, 1.0)
    y_bound: Bound = (-24.0, 24.0, 1.0)
    z_bound: Bound = (-10.0, 10.0, 20.0)
    n_trajectories: int = 1800
    vehicle_density: float = 2.0  # vehicles per 100 m of lane
    pedestrian_density: float = 3.0  # pedestrians per 100 m of sidewalk
    curved_road_prob: float = 0.6
    lane_change_prob: float = 0.25
    image_noise_std: float = 0.02
    brightness_jitter: float = 0.1
    max_view_distance: float = 150.0
    ignore_index: int = 255
    centerness_sigma: float = 3.0

    def __post_init__(self) -> None:
        checks = (
            (self.past_frames >= 1, "past_frames must be >= 1 (it counts the present frame)"),
            (self.future_frames >= 1, "future_frames must be >= 1"),
            (self.frame_dt > 0, "frame_dt must be > 0"),
            (self.n_trajectories >= 3, "n_trajectories must be >= 3 (one per command)"),
            (min(self.image_hw) >= 1, "image_hw must be positive"),
            (self.vehicle_density >= 0 and self.pedestrian_density >= 0, "densities must be >= 0"),
            (len(self.camera_names) >= 1, "camera_names must name at least one camera"),
        )
        for ok, msg in checks:
            if not ok:
                raise ConfigError(f"SceneConfig: {msg}")
        self.image_geometry().check()
        self.bev_grid()

    @classmethod
    def tiny(cls) -> SceneConfig:
        """64 x 128 images, 48 x 48 BEV at 1 m, 1800 trajectories: fast enough to train on CPU."""
        return cls()

    @classmethod
    def official(cls) -> SceneConfig:
        """The paper's sizes: 224 x 480 images (x0.3, top crop 46), 200 x 200 BEV at 0.5 m."""
        return cls(
            image_hw=(224, 480),
            resize_scale=0.3,
            top_crop=46,
            x_bound=(-50.0, 50.0, 0.5),
            y_bound=(-50.0, 50.0, 0.5),
        )

    @classmethod
    def for_model(cls, cfg: SADConfig, **overrides: Any) -> SceneConfig:
        """Scenes whose tensors fit a model config: image size, crop, cameras, frames, BEV grid."""
        values: dict[str, Any] = {
            "image_hw": tuple(cfg.image.final_dim),
            "resize_scale": cfg.image.resize_scale,
            "top_crop": cfg.image.top_crop,
            "camera_names": tuple(cfg.image.names),
            "past_frames": cfg.time_receptive_field,
            "future_frames": cfg.n_future_frames,
            "x_bound": tuple(cfg.lift.x_bound),
            "y_bound": tuple(cfg.lift.y_bound),
            "z_bound": tuple(cfg.lift.z_bound),
            "n_trajectories": cfg.planning.sample_num,
        }
        return cls(**{**values, **overrides})

    @property
    def n_cameras(self) -> int:
        """Number of cameras per frame."""
        return len(self.camera_names)

    @property
    def sequence_length(self) -> int:
        """Frames with labels: past + present + future."""
        return self.past_frames + self.future_frames

    def image_geometry(self) -> ImageGeometry:
        """Resize/crop description that sets the intrinsics."""
        return ImageGeometry(self.original_hw, self.image_hw, self.resize_scale, self.top_crop)

    def bev_grid(self) -> BevGrid:
        """The BEV label grid (x forward, y left)."""
        return BevGrid(self.x_bound, self.y_bound)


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
        (ego_sd[:, 0], float(d), 4.084, 1.85) for d in np.unique(ego_sd[:, 1].round(3))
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


@dataclass(frozen=True, slots=True)
class Scene:
    """One simulated scene: road, look, agents and ego, sampled at ``times``."""

    road: Road
    look: Look
    agents: Agents
    times: np.ndarray  # (T + 1,) seconds, present = 0
    ego_sd: np.ndarray  # (T + 1, 2) ego (s, d)
    ego_pose: np.ndarray  # (T + 1, 3) ego (x, y, yaw) in the world
    ego_speed: float  # m/s at the present frame
    ego_curvature: float  # 1/m at the present frame, positive = turning left

    @property
    def present(self) -> int:
        """Index of the present frame (t = 0)."""
        return int(np.argmin(np.abs(self.times)))


def frame_times(config: SceneConfig) -> np.ndarray:
    """Times of every simulated frame: the window plus one extra for the last ego motion."""
    k = np.arange(config.sequence_length + 1)
    return (k - (config.past_frames - 1)) * config.frame_dt


@dataclass(frozen=True, slots=True)
class EgoTrack:
    """Ego motion in road coordinates: s(t) = v t + a t^2 / 2, d(t) = lane + shift * ramp(t)."""

    speed: float
    accel: float
    lane_d: float
    shift: float
    change_start: float
    change_duration: float

    def sd(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(s, d) and their time derivatives, each (len(t), 2)."""
        u = np.clip((t - self.change_start) / self.change_duration, 0.0, 1.0)
        ramp = 0.5 - 0.5 * np.cos(np.pi * u)
        ramp_dot = 0.5 * np.pi * np.sin(np.pi * u) / self.change_duration
        pos = np.stack(
            [self.speed * t + 0.5 * self.accel * t**2, self.lane_d + self.shift * ramp], -1
        )
        vel = np.stack([self.speed + self.accel * t, self.shift * ramp_dot], -1)
        return pos, vel


def sample_ego(config: SceneConfig, road: Road, rng: np.random.Generator) -> EgoTrack:
    """Ego in a forward lane, 2-14 m/s, sometimes changing into a neighbouring forward lane."""
    forward = road.forward_lanes()
    lane = int(rng.choice(forward))
    speed, accel = rng.uniform(2.0, 14.0), rng.uniform(-0.5, 0.5)
    neighbours = [k for k in forward if abs(k - lane) == 1]
    shift = 0.0
    if neighbours and rng.random() < config.lane_change_prob:
        shift = road.lane_centre(int(rng.choice(neighbours))) - road.lane_centre(lane)
    return EgoTrack(
        speed, accel, road.lane_centre(lane), shift, rng.uniform(-1.0, 1.0), rng.uniform(2.0, 4.0)
    )


def ego_world_pose(road: Road, pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
    """Ego (x, y, yaw): on its (s, d) track, heading along its velocity."""
    x, y = road.point(pos[:, 0], pos[:, 1])
    along = vel[:, 0] * (1.0 - road.kappa * pos[:, 1])
    yaw = road.heading(pos[:, 0]) + np.arctan2(vel[:, 1], np.maximum(along, 1e-6))
    return np.stack([x, y, yaw], axis=-1)


def generate_scene(config: SceneConfig, rng: np.random.Generator) -> Scene:
    """Sample a scene: road, look, ego track and traffic that never overlaps the ego."""
    road = Road.sample(rng, config.curved_road_prob)
    look = sample_look(rng)
    times = frame_times(config)
    ego = sample_ego(config, road, rng)
    pos, vel = ego.sd(times)
    ego_pose = ego_world_pose(road, pos, vel)
    # Speed and curvature at t = 0 from a +-0.05 s finite difference of the exact track.
    near_pos, near_vel = ego.sd(np.array([-0.05, 0.0, 0.05]))
    near = ego_world_pose(road, near_pos, near_vel)
    step = float(np.hypot(*(near[2, :2] - near[0, :2])))
    curvature = float(np.angle(np.exp(1j * (near[2, 2] - near[0, 2])))) / max(step, 1e-6)
    agents = sample_agents(rng, road, times, pos, config.vehicle_density, config.pedestrian_density)
    return Scene(road, look, agents, times, pos, ego_pose, step / 0.1, curvature)
