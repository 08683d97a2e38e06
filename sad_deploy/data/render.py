"""Ray-cast rendering of a scene into the camera rig (vectorised numpy).

Each pixel's ray is intersected with the ground plane z = 0 and with every agent box (slab
method, after culling boxes to the pixel rectangle their corners project to); the nearest hit
wins. The ground is shaded by what lies there in road coordinates (asphalt, dashed lane dividers,
edge lines, sidewalk, off-road) times a tiled noise texture; boxes are shaded by their face normal
against the sun (vehicles get a dark window band); rays that miss get a sky gradient. Distance
fog, per-camera gain and Gaussian pixel noise follow.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sad_deploy.data.camera import Rig

if TYPE_CHECKING:
    from sad_deploy.data.scene import Road, Scene

_GLASS = np.array([0.13, 0.16, 0.20])
_FOG_DISTANCE = 250.0
_NEAR = 0.05


@dataclass(frozen=True, slots=True)
class Look:
    """Colours, sun direction and ground texture of a scene."""

    asphalt: np.ndarray
    offroad: np.ndarray
    sidewalk: np.ndarray
    marking: np.ndarray
    centre_marking: np.ndarray
    sky_top: np.ndarray
    sky_horizon: np.ndarray
    sun: np.ndarray
    texture: np.ndarray  # (64, 64) in [-1, 1], tiled over the ground
    texel: float = 0.4


def sample_look(rng: np.random.Generator) -> Look:
    """Random but plausible colours and a smoothed noise texture."""

    def jitter(base: list[float], amp: float) -> np.ndarray:
        return np.clip(np.asarray(base) + rng.uniform(-amp, amp, 3), 0.0, 1.0)

    grass = [0.30, 0.45, 0.20] if rng.random() < 0.6 else [0.50, 0.42, 0.30]
    raw = rng.uniform(-1.0, 1.0, (64, 64))
    smooth = sum(np.roll(np.roll(raw, a, 0), b, 1) for a in (-1, 0, 1) for b in (-1, 0, 1)) / 3.0
    azimuth, elevation = rng.uniform(0, 2 * np.pi), rng.uniform(0.5, 1.2)
    sun = np.array(
        [
            np.cos(azimuth) * np.cos(elevation),
            np.sin(azimuth) * np.cos(elevation),
            np.sin(elevation),
        ]
    )
    return Look(
        asphalt=jitter([0.32, 0.32, 0.34], 0.05),
        offroad=jitter(grass, 0.06),
        sidewalk=jitter([0.62, 0.60, 0.57], 0.05),
        marking=np.array([0.93, 0.93, 0.90]),
        centre_marking=np.array([0.90, 0.75, 0.20]),
        sky_top=jitter([0.40, 0.60, 0.90], 0.05),
        sky_horizon=jitter([0.85, 0.88, 0.93], 0.03),
        sun=sun,
        texture=np.clip(smooth, -1.0, 1.0),
    )


@dataclass(frozen=True, slots=True)
class RenderOptions:
    """Rendering knobs: view distance and photometric noise (0 for exact colours)."""

    max_distance: float = 150.0
    noise_std: float = 0.02
    brightness_jitter: float = 0.1


# Ground classes: index into the palette and texture-amplitude tables built per look.
_ASPHALT, _SIDEWALK, _OFFROAD, _MARKING, _CENTRE, _CURB = range(6)
_TEXTURE_AMP = np.array([0.08, 0.06, 0.25, 0.02, 0.02, 0.06], dtype=np.float32)


def ground_colour(road: Road, look: Look, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """RGB (M, 3) float32 of ground points at world (x, y)."""
    s, d = road.to_road(x, y)
    ad = np.abs(d)
    hw, sw = road.half_width, road.sidewalk_width
    cls = np.where(ad <= hw, _ASPHALT, np.where(ad <= hw + sw, _SIDEWALK, _OFFROAD))
    cls[(ad > hw) & (ad < hw + 0.2)] = _CURB
    marking = (ad > hw - 0.35) & (ad < hw - 0.2)
    offsets, centre = road.dividers()
    dashed = np.mod(s, 9.0) < 3.0
    for offset, is_centre in zip(offsets, centre, strict=True):
        near = np.abs(d - offset)
        if is_centre:
            cls[near < 0.1] = _CENTRE
        else:
            marking |= (near < 0.075) & dashed
    cls[marking] = _MARKING
    palette = np.stack(
        [
            look.asphalt,
            look.sidewalk,
            look.offroad,
            look.marking,
            look.centre_marking,
            0.8 * look.sidewalk,
        ]
    ).astype(np.float32)
    n = look.texture.shape[0]
    ti = np.floor(x / look.texel).astype(np.int64) % n
    tj = np.floor(y / look.texel).astype(np.int64) % n
    shade = 1.0 + _TEXTURE_AMP[cls] * look.texture[ti, tj].astype(np.float32)
    return palette[cls] * shade[:, None]


def _corners(size: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """World corners (K, 8, 3) of boxes standing on the ground."""
    signs = np.array(
        [[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (0, 1)], dtype=np.float64
    )
    local = signs[None] * np.stack([size[:, 0] / 2, size[:, 1] / 2, size[:, 2]], -1)[:, None]
    cos, sin = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    x = poses[:, :1] + cos * local[..., 0] - sin * local[..., 1]
    y = poses[:, 1:2] + sin * local[..., 0] + cos * local[..., 1]
    return np.stack([x, y, local[..., 2]], -1)


def _pixel_rects(
    cam_pts: np.ndarray, k: np.ndarray, hw: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Pixel rectangles (K, 4) = (r0, r1, c0, c1) of projected boxes, and which are visible.

    A box partly behind the camera has an unbounded projection, so it gets the whole image.
    """
    h, w = hw
    z = cam_pts[..., 2]
    in_front = z > _NEAR
    zs = np.where(in_front, z, 1.0)
    u = k[0, 0] * cam_pts[..., 0] / zs + k[0, 2]
    v = k[1, 1] * cam_pts[..., 1] / zs + k[1, 2]
    rects = np.stack(
        [
            np.clip(np.floor(v.min(-1)), 0, h),
            np.clip(np.ceil(v.max(-1)) + 1, 0, h),
            np.clip(np.floor(u.min(-1)), 0, w),
            np.clip(np.ceil(u.max(-1)) + 1, 0, w),
        ],
        axis=-1,
    ).astype(np.int64)
    straddles = in_front.any(-1) & ~in_front.all(-1)
    rects[straddles] = (0, h, 0, w)
    visible = in_front.any(-1) & (rects[:, 0] < rects[:, 1]) & (rects[:, 2] < rects[:, 3])
    return rects, visible


def _box_hits(
    origin: np.ndarray, dirs: np.ndarray, size: np.ndarray, pose: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Slab test of rays (M, 3) against a box: hit ray indices, distance, face normal, height.

    The distance is the entry ray parameter and the height that of the entry point above ground.
    """
    cos, sin = np.cos(pose[2]), np.sin(pose[2])
    rot = np.array([[cos, sin, 0.0], [-sin, cos, 0.0], [0.0, 0.0, 1.0]])  # ego -> box axes
    half = 0.5 * size
    o = rot @ (origin - np.array([pose[0], pose[1], half[2]]))
    dl = dirs @ rot.T
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dl
        t1, t2 = (-half - o) * inv, (half - o) * inv
    t_lo = np.minimum(t1, t2)
    t_near, t_far = t_lo.max(-1), np.maximum(t1, t2).min(-1)
    rays = np.flatnonzero((t_far >= t_near) & (t_near > _NEAR))
    t_hit, d_hit = t_near[rays], dl[rays]
    axis = t_lo[rays].argmax(-1)
    sign = -np.sign(d_hit[np.arange(len(rays)), axis])
    normal = rot[axis] * sign[:, None]  # rows of the ego -> box rotation are the box axes
    height = o[2] + t_hit * d_hit[:, 2] + half[2]
    return rays, t_hit, normal, height


def _box_colour(
    colour: np.ndarray,
    normal: np.ndarray,
    height: np.ndarray,
    box_h: float,
    glass: bool,
    sun: np.ndarray,
) -> np.ndarray:
    """Lambert shading of a box face, with a window band on vehicle sides."""
    shade = 0.45 + 0.55 * np.clip(normal @ sun, 0.0, 1.0)
    out = colour[None, :] * shade[:, None]
    if glass:
        band = (height > 0.55 * box_h) & (height < 0.88 * box_h) & (np.abs(normal[:, 2]) < 0.5)
        out[band] = _GLASS * shade[band, None]
    return out


def _in_frame(scene: Scene, frame: int, poses: np.ndarray) -> np.ndarray:
    """World poses (K, 3) in the ego frame of ``frame``."""
    x0, y0, yaw0 = scene.ego_pose[frame]
    c, s = np.cos(yaw0), np.sin(yaw0)
    dx, dy = poses[:, 0] - x0, poses[:, 1] - y0
    return np.stack([c * dx + s * dy, -s * dx + c * dy, poses[:, 2] - yaw0], axis=-1)


@dataclass(slots=True)
class _Canvas:
    """Flat per-pixel buffers of one frame: colour, depth (ray parameter) and agent id."""

    rgb: np.ndarray  # (N * P, 3) float32
    depth: np.ndarray  # (N * P,)
    ids: np.ndarray  # (N * P,) int32, -1 = no agent


def _cast_boxes(scene: Scene, frame: int, rig: Rig, canvas: _Canvas, max_distance: float) -> None:
    """Draw every agent box into the canvas where it is nearer than what is there."""
    from sad_deploy.data.scene import VEHICLE  # scene imports this module: import at call time

    agents = scene.agents
    if len(agents) == 0:
        return
    n_cam, n_pix, _ = rig.rays_ego.shape
    h, w = rig.image_hw
    poses = _in_frame(scene, frame, agents.poses[frame])
    corners = _corners(agents.size, poses)
    in_range = np.hypot(poses[:, 0], poses[:, 1]) < max_distance
    yaw0 = scene.ego_pose[frame, 2]
    rot_sun = np.array(
        [[np.cos(yaw0), np.sin(yaw0), 0], [-np.sin(yaw0), np.cos(yaw0), 0], [0, 0, 1]]
    )
    sun = rot_sun @ scene.look.sun
    pix = np.arange(n_pix).reshape(h, w)
    fog = scene.look.sky_horizon.astype(np.float32)
    for cam in range(n_cam):
        rot, origin = rig.extrinsics[cam, :3, :3], rig.extrinsics[cam, :3, 3]
        rects, visible = _pixel_rects((corners - origin) @ rot, rig.intrinsics[cam], (h, w))
        for k in np.flatnonzero(visible & in_range):
            r0, r1, c0, c1 = rects[k]
            idx = pix[r0:r1, c0:c1].ravel()
            rays, t, normal, height = _box_hits(
                origin, rig.rays_ego[cam, idx], agents.size[k], poses[k]
            )
            flat = idx[rays] + cam * n_pix
            closer = t < canvas.depth[flat]
            if not closer.any():
                continue
            sel, t = flat[closer], t[closer]
            glass = bool(agents.kind[k] == VEHICLE)
            colour = _box_colour(
                agents.colour[k], normal[closer], height[closer], agents.size[k, 2], glass, sun
            )
            keep = np.exp(-t / _FOG_DISTANCE)[:, None]
            canvas.rgb[sel] = colour * keep + fog * (1.0 - keep)
            canvas.depth[sel] = t
            canvas.ids[sel] = k


def _background(scene: Scene, frame: int, rig: Rig, max_distance: float) -> _Canvas:
    """Sky and textured ground of one frame, with distance fog."""
    look = scene.look
    horizon = look.sky_horizon.astype(np.float32)
    rgb = rig.sky_mix[:, None] * (look.sky_top - look.sky_horizon).astype(np.float32) + horizon
    depth = np.full(rgb.shape[0], np.inf)
    flat_t = rig.ground_t.reshape(-1)
    near = flat_t[rig.ground_idx] < max_distance
    idx, local, t = rig.ground_idx[near], rig.ground_xy[near], flat_t[rig.ground_idx[near]]
    x0, y0, yaw0 = scene.ego_pose[frame]
    c, s = np.cos(yaw0), np.sin(yaw0)
    gx, gy = x0 + c * local[:, 0] - s * local[:, 1], y0 + s * local[:, 0] + c * local[:, 1]
    keep = np.exp(-t / _FOG_DISTANCE)[:, None]
    rgb[idx] = ground_colour(scene.road, look, gx, gy) * keep + look.sky_horizon * (1.0 - keep)
    depth[idx] = t
    return _Canvas(rgb, depth, np.full(rgb.shape[0], -1, dtype=np.int32))


def _add_noise(rgb: np.ndarray, options: RenderOptions, rng: np.random.Generator) -> np.ndarray:
    """Per-camera gain jitter and zero-mean pixel noise of std ``noise_std``."""
    jitter = options.brightness_jitter
    gain = (1.0 + rng.uniform(-jitter, jitter, (len(rgb), 1, 1))).astype(np.float32)
    # Triangular noise (sum of two uniforms) has the requested std and is ~10x cheaper to draw
    # than Gaussian noise; at a few percent of full scale the two are indistinguishable.
    noise = rng.random(rgb.shape, dtype=np.float32) + rng.random(rgb.shape, dtype=np.float32) - 1.0
    return rgb * gain + noise * np.float32(options.noise_std * np.sqrt(6.0))


@dataclass(frozen=True, slots=True)
class RenderedFrame:
    """One frame of every camera: RGB in [0, 1], agent ids (-1 = none) and z-depth (inf = sky)."""

    image: np.ndarray  # (N, 3, H, W) float32
    ids: np.ndarray  # (N, H, W) int32
    depth: np.ndarray  # (N, H, W) float64, camera z (the rays are scaled to z = 1)


def render_views(
    scene: Scene,
    rig: Rig,
    frame: int,
    options: RenderOptions,
    rng: np.random.Generator | None = None,
) -> RenderedFrame:
    """Render one frame into every camera of the rig."""
    canvas = _background(scene, frame, rig, options.max_distance)
    _cast_boxes(scene, frame, rig, canvas, options.max_distance)
    n_cam = rig.rays_ego.shape[0]
    h, w = rig.image_hw
    rgb = canvas.rgb.reshape(n_cam, h * w, 3)
    if rng is not None and (options.noise_std > 0 or options.brightness_jitter > 0):
        rgb = _add_noise(rgb, options, rng)
    image = np.clip(rgb, 0.0, 1.0).reshape(n_cam, h, w, 3).transpose(0, 3, 1, 2)
    return RenderedFrame(
        np.ascontiguousarray(image, dtype=np.float32),
        canvas.ids.reshape(n_cam, h, w),
        canvas.depth.reshape(n_cam, h, w),
    )


def render_frame(
    scene: Scene,
    rig: Rig,
    frame: int,
    options: RenderOptions,
    rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Render one frame: RGB (N, 3, H, W) float32 in [0, 1] and agent ids (N, H, W) (-1 = none)."""
    views = render_views(scene, rig, frame, options, rng)
    return views.image, views.ids
