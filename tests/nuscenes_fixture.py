"""A tiny but complete nuScenes-format dataset, written to a temp dir for the loader tests.

One log (boston-seaport), one scene of 12 key frames at 2 Hz, 6 cameras (160x90 JPEGs), lidar
sample_data for the ego poses, five annotated instances, a map expansion JSON with a drivable
polygon (with a hole) and a lane divider, and CAN-bus pose/steering messages. The ego drives
an arc at constant speed and yaw rate, so every pose is known in closed form (`Truth`, in
`tests.nuscenes_truth`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from tests.nuscenes_truth import Truth, quat, rot_z

VERSION = "v1.0-fixture"
SCENE = "scene-0001"
LOCATION = "boston-seaport"
CAMERAS = (
    "CAM_FRONT_LEFT",
    "CAM_FRONT",
    "CAM_FRONT_RIGHT",
    "CAM_BACK_LEFT",
    "CAM_BACK",
    "CAM_BACK_RIGHT",
)
CAM_YAW_DEG = (55.0, 0.0, -55.0, 110.0, 180.0, -110.0)
IMAGE_HW = (90, 160)
K = ((100.0, 0.0, 80.0), (0.0, 100.0, 45.0), (0.0, 0.0, 1.0))
MARKER_UV = (100, 50)  # centre of the white square drawn on every CAM_FRONT image
CAM_MOUNT = (1.7, 0.0, 1.5)
LIDAR_MOUNT = (0.94, 0.0, 1.84)
# Camera axes (x right, y down, z forward) expressed in the ego frame (x fwd, y left, z up).
CAM_BASE = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
N_SAMPLES = 12
T0_US = 1_533_151_603_547_590
REFERENCE_SAMPLE = 2  # map and static objects are laid out in this sample's flat frame


def _token(kind: str, *parts: object) -> str:
    return "-".join([kind, *map(str, parts)])


class _Writer:
    def __init__(self, root: Path, truth: Truth) -> None:
        self.root, self.truth = root, truth
        self.t: dict[str, list[dict[str, Any]]] = {}

    def add(self, table: str, **row: Any) -> str:
        self.t.setdefault(table, []).append(row)
        return str(row["token"])

    def ego_pose(self, t_s: float) -> str:
        pos, yaw = self.truth.pose(t_s)
        token = _token("ego", round(t_s * 1e6))
        if token not in {r["token"] for r in self.t.get("ego_pose", [])}:
            self.add(
                "ego_pose",
                token=token,
                timestamp=T0_US + round(t_s * 1e6),
                translation=pos.tolist(),
                rotation=quat(rot_z(yaw)),
            )
        return token

    def sensors(self) -> None:
        self.add("sensor", token="sensor-lidar", channel="LIDAR_TOP", modality="lidar")
        self.add(
            "calibrated_sensor",
            token="calib-lidar",
            sensor_token="sensor-lidar",
            translation=list(LIDAR_MOUNT),
            rotation=quat(rot_z(-np.pi / 2)),
            camera_intrinsic=[],
        )
        for cam, yaw in zip(CAMERAS, CAM_YAW_DEG, strict=True):
            rot = rot_z(np.radians(yaw)) @ CAM_BASE
            mount = (
                rot_z(np.radians(yaw)) @ np.array(CAM_MOUNT)
                if cam != "CAM_FRONT"
                else np.array(CAM_MOUNT)
            )
            self.add("sensor", token=_token("sensor", cam), channel=cam, modality="camera")
            self.add(
                "calibrated_sensor",
                token=_token("calib", cam),
                sensor_token=_token("sensor", cam),
                translation=mount.tolist(),
                rotation=quat(rot),
                camera_intrinsic=[list(r) for r in K],
            )

    def image(self, cam_index: int, sample: int) -> str:
        rel = f"samples/{CAMERAS[cam_index]}/fixture__{CAMERAS[cam_index]}__{sample:02d}.jpg"
        path = self.root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        if CAMERAS[cam_index] == "CAM_FRONT":
            arr = np.zeros((*IMAGE_HW, 3), np.uint8)
            u, v = MARKER_UV
            arr[v - 4 : v + 4, u - 4 : u + 4] = 255
        else:
            arr = np.empty((*IMAGE_HW, 3), np.uint8)
            arr[:] = camera_colour(cam_index)
        Image.fromarray(arr).save(path, quality=95)
        return rel


def camera_colour(cam_index: int) -> tuple[int, int, int]:
    """Uniform RGB of the non-front cameras."""
    return (40 * cam_index + 20, 200 - 30 * cam_index, 50 + 25 * cam_index)


def _samples(w: _Writer) -> None:
    tokens = [_token("sample", i) for i in range(N_SAMPLES)]
    for i, tok in enumerate(tokens):
        t = i * 0.5
        w.add(
            "sample",
            token=tok,
            timestamp=T0_US + round(t * 1e6),
            scene_token="scene-a",
            prev=tokens[i - 1] if i else "",
            next=tokens[i + 1] if i + 1 < N_SAMPLES else "",
        )
        _sample_data(w, i, tok, t)
    w.add(
        "scene",
        token="scene-a",
        log_token="log-a",
        nbr_samples=N_SAMPLES,
        first_sample_token=tokens[0],
        last_sample_token=tokens[-1],
        name=SCENE,
        description="fixture arc",
    )


def _sample_data(w: _Writer, i: int, tok: str, t: float) -> None:
    """Lidar key frame, one non-key sweep and the six camera key frames of sample i."""
    lidar = f"samples/LIDAR_TOP/fixture__LIDAR_TOP__{i:02d}.pcd.bin"
    (w.root / lidar).parent.mkdir(parents=True, exist_ok=True)
    (w.root / lidar).write_bytes(b"")
    w.add(
        "sample_data",
        token=_token("sd-lidar", i),
        sample_token=tok,
        ego_pose_token=w.ego_pose(t),
        calibrated_sensor_token="calib-lidar",
        timestamp=T0_US + round(t * 1e6),
        fileformat="pcd",
        is_key_frame=True,
        height=0,
        width=0,
        filename=lidar,
        prev="",
        next="",
    )
    # A non-key-frame sweep that the loader must ignore.
    w.add(
        "sample_data",
        token=_token("sd-sweep", i),
        sample_token=tok,
        ego_pose_token=w.ego_pose(t + 0.05),
        calibrated_sensor_token="calib-lidar",
        timestamp=T0_US + round((t + 0.05) * 1e6),
        fileformat="pcd",
        is_key_frame=False,
        height=0,
        width=0,
        filename=lidar,
        prev="",
        next="",
    )
    for c, cam in enumerate(CAMERAS):
        tc = t + w.truth.cam_delay_s[c]
        w.add(
            "sample_data",
            token=_token("sd", cam, i),
            sample_token=tok,
            ego_pose_token=w.ego_pose(tc),
            calibrated_sensor_token=_token("calib", cam),
            timestamp=T0_US + round(tc * 1e6),
            fileformat="jpg",
            is_key_frame=True,
            height=IMAGE_HW[0],
            width=IMAGE_HW[1],
            filename=w.image(c, i),
            prev="",
            next="",
        )


# (instance, category, visibility, size (w, l, h), first sample, where): "follow" boxes keep their
# pose in the ego frame of every sample, "static" ones are fixed in the reference sample's frame.
OBJECTS = (
    ("lead-car", "vehicle.car", "4", (2.0, 4.0, 1.6), 0, "follow", (10.0, 5.0)),
    ("walker", "human.pedestrian.adult", "4", (0.6, 0.6, 1.8), 0, "static", (-6.0, -8.0)),
    ("hidden-car", "vehicle.car", "1", (2.0, 4.0, 1.6), 0, "follow", (20.0, -10.0)),
    ("barrier", "movable_object.barrier", "4", (0.5, 2.0, 1.0), 0, "follow", (0.0, 15.0)),
    ("late-truck", "vehicle.truck", "4", (2.5, 6.0, 3.0), 4, "follow", (-15.0, 3.0)),
)


def _annotations(w: _Writer) -> None:
    for cat in sorted({o[1] for o in OBJECTS}):
        w.add("category", token=_token("cat", cat), name=cat, description="")
    for inst, cat, vis, size, first, mode, xy in OBJECTS:
        frames = range(first, N_SAMPLES)
        w.add(
            "instance",
            token=inst,
            category_token=_token("cat", cat),
            nbr_annotations=len(frames),
            first_annotation_token=_token("ann", inst, first),
            last_annotation_token=_token("ann", inst, N_SAMPLES - 1),
        )
        for i in frames:
            ref = i if mode == "follow" else REFERENCE_SAMPLE
            centre = w.truth.to_world(ref, np.array([[xy[0], xy[1], size[2] / 2]]))[0]
            yaw = w.truth.pose(ref * 0.5)[1]
            w.add(
                "sample_annotation",
                token=_token("ann", inst, i),
                sample_token=_token("sample", i),
                instance_token=inst,
                visibility_token=vis,
                attribute_tokens=[],
                translation=centre.tolist(),
                size=list(size),
                rotation=quat(rot_z(yaw)),
                prev="",
                next="",
                num_lidar_pts=10,
                num_radar_pts=0,
            )
    for level, name in enumerate(("v0-40", "v40-60", "v60-80", "v80-100"), start=1):
        w.add("visibility", token=str(level), level=name, description="")
    w.add("attribute", token="attr-moving", name="vehicle.moving", description="")
    w.add(
        "log",
        token="log-a",
        logfile="fixture",
        vehicle="n015",
        date_captured="2018-08-01",
        location=LOCATION,
    )
    w.add(
        "map",
        token="map-a",
        log_tokens=["log-a"],
        category="semantic_prior",
        filename="maps/fixture.png",
    )


# Map geometry in the reference sample's ego frame (metres).
DRIVABLE = ((-40.0, -7.0), (45.0, -7.0), (45.0, 9.0), (-40.0, 9.0))
ISLAND = ((20.0, -4.0), (24.0, -4.0), (24.0, -2.0), (20.0, -2.0))
LANE_DIVIDER = ((-40.0, 2.2), (0.0, 2.2), (45.0, 2.2))


def _map(w: _Writer) -> None:
    def world(points: tuple[tuple[float, float], ...]) -> np.ndarray:
        return w.truth.to_world(REFERENCE_SAMPLE, np.array([[x, y, 0.0] for x, y in points]))

    nodes: list[dict[str, Any]] = []

    def node_tokens(name: str, points: tuple[tuple[float, float], ...]) -> list[str]:
        out = []
        for k, p in enumerate(world(points)):
            nodes.append({"token": f"node-{name}-{k}", "x": float(p[0]), "y": float(p[1])})
            out.append(f"node-{name}-{k}")
        return out

    js = {
        "version": "1.3",
        "canvas_edge": [3000.0, 2200.0],
        "polygon": [
            {
                "token": "poly-drive",
                "exterior_node_tokens": node_tokens("drive", DRIVABLE),
                "holes": [{"node_tokens": node_tokens("island", ISLAND)}],
            }
        ],
        "line": [{"token": "line-lane", "node_tokens": node_tokens("lane", LANE_DIVIDER)}],
        "drivable_area": [{"token": "da-0", "polygon_tokens": ["poly-drive"]}],
        "lane_divider": [{"token": "ld-0", "line_token": "line-lane", "lane_divider_segments": []}],
        "road_divider": [],
    }
    js["node"] = nodes
    path = w.root / "maps" / "expansion" / f"{LOCATION}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(js))


def can_speed(k: int) -> float:
    """Longitudinal speed of CAN pose message k (50 Hz)."""
    return 5.0 + 0.001 * k


def _can_bus(w: _Writer) -> None:
    start = T0_US - 1_000_000
    n = int((N_SAMPLES * 0.5 + 2) * 50)
    pose = [
        {"utime": start + 20_000 * k, "vel": [can_speed(k), 0.0, 0.0], "pos": [0.0, 0.0, 0.0]}
        for k in range(n)
    ]
    steer = [
        {"utime": start + 10_000 * k, "value": w.truth.steering + 1e-4 * k} for k in range(2 * n)
    ]
    can = w.root / "can_bus"
    can.mkdir(parents=True, exist_ok=True)
    (can / f"{SCENE}_pose.json").write_text(json.dumps(pose))
    (can / f"{SCENE}_steeranglefeedback.json").write_text(json.dumps(steer))


def write_fixture(root: Path, truth: Truth | None = None) -> Truth:
    """Write the dataset under `root` (dataroot) and return its ground truth."""
    truth = truth or Truth()
    w = _Writer(root, truth)
    w.sensors()
    _samples(w)
    _annotations(w)
    _map(w)
    _can_bus(w)
    table_dir = root / VERSION
    table_dir.mkdir(parents=True, exist_ok=True)
    for name, rows in w.t.items():
        (table_dir / f"{name}.json").write_text(json.dumps(rows))
    return truth
