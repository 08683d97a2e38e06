"""World model of the synthetic driving scenes: configuration, the ego track and the scene.

The road (`sad_deploy.data.road`, whose frame is the world frame) and the traffic on it
(`sad_deploy.data.traffic`) live in their own modules; their public names are re-exported here.
Frame k of a scene is at time ``(k - (past_frames - 1)) * frame_dt``, so the present frame is at
t = 0; one frame beyond the window is simulated for the last ego motion.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from sad_deploy.data.camera import RIG, ImageGeometry
from sad_deploy.data.render import Look, sample_look
from sad_deploy.data.road import Road
from sad_deploy.data.traffic import PEDESTRIAN, VEHICLE, Agents, sample_agents
from sad_deploy.errors import ConfigError
from sad_deploy.sad.bev_grid import BevGrid

if TYPE_CHECKING:
    from sad_deploy.sad.config import SADConfig

__all__ = [
    "ALL_CAMERAS",
    "PEDESTRIAN",
    "VEHICLE",
    "Agents",
    "EgoTrack",
    "Road",
    "Scene",
    "SceneConfig",
    "ego_world_pose",
    "frame_times",
    "generate_scene",
    "sample_agents",
    "sample_ego",
]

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
    # Depth-bin targets of the lift (the ``depth`` field) for these bins; None: no such field.
    depth_bound: Bound | None = None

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
