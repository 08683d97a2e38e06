"""Tests of the synthetic scene generator: conventions, geometry, determinism, files."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from sad_deploy.data.camera import build_rig, project
from sad_deploy.data.geometry import invert_rigid, mat2pose_vec, planar_pose_matrix, pose_vec2mat
from sad_deploy.data.labels import to_present_frame
from sad_deploy.data.render import RenderOptions, render_frame
from sad_deploy.data.sampler import command_from_trajectory, sample_trajectories
from sad_deploy.data.scene import PEDESTRIAN, VEHICLE, Agents, Scene, SceneConfig, generate_scene
from sad_deploy.data.synthetic import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    SyntheticDataset,
    collate,
    load_scene,
    sample_from_scene,
    save_scene,
)
from sad_deploy.errors import ConfigError, DataError

TINY = SceneConfig.tiny()
EXACT = dataclasses.replace(TINY, image_noise_std=0.0, brightness_jitter=0.0)
S, F, N = TINY.past_frames, TINY.future_frames, TINY.n_cameras


@pytest.fixture(scope="module")
def sample() -> dict[str, torch.Tensor | str]:
    return SyntheticDataset(TINY, 4, seed=7)[1]


def test_shapes_and_dtypes_at_tiny(sample: dict[str, torch.Tensor | str]) -> None:
    x, y = 48, 48
    expected = {
        "image": ((S, N, 3, 64, 128), torch.float32),
        "intrinsics": ((S, N, 3, 3), torch.float32),
        "extrinsics": ((S, N, 4, 4), torch.float32),
        "future_egomotion": ((S + F, 6), torch.float32),
        "segmentation": ((S + F, 1, x, y), torch.int64),
        "pedestrian": ((S + F, 1, x, y), torch.int64),
        "instance": ((S + F, x, y), torch.int64),
        "centerness": ((S + F, 1, x, y), torch.float32),
        "offset": ((S + F, 2, x, y), torch.float32),
        "flow": ((S + F, 2, x, y), torch.float32),
        "hdmap": ((2, x, y), torch.int64),
        "gt_trajectory": ((F + 1, 3), torch.float32),
        "sample_trajectory": ((1800, F + 1, 3), torch.float32),
        "target_point": ((2,), torch.float32),
    }
    assert set(sample) == set(expected) | {"command"}
    for key, (shape, dtype) in expected.items():
        value = sample[key]
        assert isinstance(value, torch.Tensor)
        assert tuple(value.shape) == shape, key
        assert value.dtype == dtype, key
    assert sample["command"] in ("LEFT", "FORWARD", "RIGHT")
    assert torch.equal(sample["target_point"], torch.zeros(2))  # type: ignore[arg-type]


def test_same_seed_same_tensors_different_seed_different() -> None:
    a, b = SyntheticDataset(TINY, 3, seed=5)[2], SyntheticDataset(TINY, 3, seed=5)[2]
    for key, value in a.items():
        twin = b[key]
        if isinstance(value, torch.Tensor):
            assert isinstance(twin, torch.Tensor) and torch.equal(value, twin), key
        else:
            assert value == twin
    c = SyntheticDataset(TINY, 3, seed=6)[2]
    d = SyntheticDataset(TINY, 3, seed=5)[1]
    for other in (c, d):
        for key in ("image", "sample_trajectory", "segmentation"):
            mine, theirs = a[key], other[key]
            assert isinstance(mine, torch.Tensor) and isinstance(theirs, torch.Tensor)
            assert not torch.equal(mine, theirs), key


def _scene_with(base: Scene, offsets: list[tuple[float, float]], kinds: list[int]) -> Scene:
    """The base scene with its agents replaced by parked boxes at present ego-frame offsets."""
    x0, y0, yaw0 = base.ego_pose[base.present]
    c, s = np.cos(yaw0), np.sin(yaw0)
    poses = np.array([[x0 + c * dx - s * dy, y0 + s * dx + c * dy, yaw0] for dx, dy in offsets])
    sizes = np.array([[4.5, 1.9, 1.6] if k == VEHICLE else [0.7, 0.7, 1.8] for k in kinds])
    colours = np.array([[0.9, 0.1, 0.1], [0.1, 0.2, 0.9]])[: len(kinds)]
    agents = Agents(
        np.array(kinds),
        sizes,
        colours,
        np.broadcast_to(poses, (len(base.times), *poses.shape)).copy(),
    )
    return dataclasses.replace(base, agents=agents)


def test_box_centre_projects_onto_its_pixel_and_bev_cell() -> None:
    base = generate_scene(TINY, np.random.default_rng(3))
    scene = _scene_with(base, [(12.3, 0.2), (9.2, 3.3)], [VEHICLE, PEDESTRIAN])
    rig = build_rig(TINY.camera_names, TINY.image_geometry())
    rgb, ids = render_frame(
        scene, rig, scene.present, RenderOptions(noise_std=0.0, brightness_jitter=0.0)
    )
    front = TINY.camera_names.index("CAM_FRONT")
    sample = sample_from_scene(scene, EXACT, np.random.default_rng(0), rig)
    image = sample["image"]
    assert isinstance(image, torch.Tensor)
    grid = TINY.bev_grid()
    for k, (dx, dy) in enumerate([(12.3, 0.2), (9.2, 3.3)]):
        centre = np.array([[dx, dy, scene.agents.size[k, 2] / 2]])
        u, v, depth = project(centre, rig.intrinsics[front], rig.extrinsics[front])[0]
        row, col = round(v), round(u)
        assert depth > 0 and 0 <= row < 64 and 0 <= col < 128
        assert ids[front, row, col] == k
        # Shading scales the base colour, so its chromaticity survives (fog adds a little grey).
        # Vehicles have a dark window band at mid height: check their paint low on the rear face.
        size = scene.agents.size[k]
        paint = np.array([[dx - size[0] / 2, dy, 0.25 * size[2]]])
        if scene.agents.kind[k] == VEHICLE:
            u, v, _ = project(paint, rig.intrinsics[front], rig.extrinsics[front])[0]
            row, col = round(v), round(u)
            assert ids[front, row, col] == k
        pixel = rgb[front, :, row, col]
        base_colour = scene.agents.colour[k]
        assert np.argmax(pixel) == np.argmax(base_colour)
        assert (
            np.dot(pixel / np.linalg.norm(pixel), base_colour / np.linalg.norm(base_colour)) > 0.9
        )
        normalised = image[S - 1, front, :, row, col].numpy()
        np.testing.assert_allclose(normalised * IMAGENET_STD + IMAGENET_MEAN, pixel, atol=1e-5)
        # Cell i spans x0 + i*dx +- dx/2, i.e. [lower + i*dx, lower + (i+1)*dx).
        i = int((dx - TINY.x_bound[0]) // TINY.x_bound[2])
        j = int((dy - TINY.y_bound[0]) // TINY.y_bound[2])
        assert abs(grid.first_centre[0] + i * grid.step[0] - dx) <= grid.step[0] / 2
        label = "segmentation" if scene.agents.kind[k] == VEHICLE else "pedestrian"
        assert sample[label][S - 1, 0, i, j] == 1  # type: ignore[index]
    assert sample["instance"][S - 1, 36, 24] == 1  # type: ignore[index]


def test_generated_vehicles_seen_where_they_project_unless_occluded() -> None:
    rig = build_rig(TINY.camera_names, TINY.image_geometry())
    grid = TINY.bev_grid()
    front = TINY.camera_names.index("CAM_FRONT")
    direct = 0
    for seed in range(6):
        scene = generate_scene(TINY, np.random.default_rng(seed))
        p = scene.present
        _, ids = render_frame(scene, rig, p, RenderOptions(noise_std=0.0, brightness_jitter=0.0))
        sample = sample_from_scene(scene, EXACT, np.random.default_rng(0), rig)
        local = to_present_frame(scene, scene.agents.poses[p])
        cam_pos = rig.extrinsics[front, :3, 3]
        for k in np.flatnonzero(scene.agents.kind == VEHICLE):
            centre = np.array([[local[k, 0], local[k, 1], scene.agents.size[k, 2] / 2]])
            u, v, depth = project(centre, rig.intrinsics[front], rig.extrinsics[front])[0]
            if 3.0 < depth < 40.0 and 0 <= round(v) < 64 and 0 <= round(u) < 128:
                seen = ids[front, round(v), round(u)]
                assert seen >= 0, "a vehicle centre pixel shows no box at all"
                if seen == k:
                    direct += 1
                else:  # only a nearer box may hide it
                    occluder = to_present_frame(scene, scene.agents.poses[p, seen][None])[0]
                    assert np.hypot(*(occluder[:2] - cam_pos[:2])) < np.hypot(
                        *(centre[0, :2] - cam_pos[:2])
                    )
            i, j = grid.cell_round_half_up(local[k, 0], local[k, 1])
            if 0 <= i < grid.nx and 0 <= j < grid.ny:
                assert sample["segmentation"][p, 0, i, j] == 1  # type: ignore[index]
    assert direct >= 3


def test_hdmap_marks_ego_cell_drivable_and_has_dividers(
    sample: dict[str, torch.Tensor | str],
) -> None:
    hdmap = sample["hdmap"]
    assert isinstance(hdmap, torch.Tensor)
    assert hdmap[1, 24, 24] == 1  # the ego stands on the road, at the grid centre (x, y ~ 0)
    assert hdmap[0].sum() > 0 and hdmap[1].sum() > hdmap[0].sum()
    assert set(torch.unique(hdmap).tolist()) <= {0, 1}


def test_instance_targets_are_consistent(sample: dict[str, torch.Tensor | str]) -> None:
    instance, centerness, offset = sample["instance"], sample["centerness"], sample["offset"]
    assert isinstance(instance, torch.Tensor) and isinstance(offset, torch.Tensor)
    assert isinstance(centerness, torch.Tensor)
    mask = instance > 0
    assert mask.any()
    assert torch.all(offset[:, 0][~mask] == TINY.ignore_index)
    assert torch.all(offset[:, 0][mask].abs() < 48)
    assert float(centerness.max()) == pytest.approx(1.0)
    seg = sample["segmentation"]
    assert isinstance(seg, torch.Tensor)
    assert torch.equal(seg[:, 0] > 0, mask)


def test_sampler_sorted_by_final_lateral_and_deterministic() -> None:
    trajs = sample_trajectories(np.random.default_rng(1), 8.0, 0.02, 1800, 6, 0.5)
    assert trajs.shape == (1800, 7, 3)
    assert np.all(np.diff(trajs[:, -1, 0]) >= 0)
    np.testing.assert_array_equal(trajs[:, 0], 0.0)
    assert np.sum(trajs[:, -1, 0] == 0.0) >= 360  # the straight lines
    again = sample_trajectories(np.random.default_rng(1), 8.0, 0.02, 1800, 6, 0.5)
    np.testing.assert_array_equal(trajs, again)
    # A left-steering ego bends its (unmirrored) curves left, so most of the left third is left.
    assert np.mean(trajs[:600, -1, 0] < 0) > 0.9 and np.mean(trajs[1200:, -1, 0] > 0) > 0.9


@pytest.mark.parametrize(
    ("final_x", "command"),
    [
        (2.0, "RIGHT"),
        (5.0, "RIGHT"),
        (1.99, "FORWARD"),
        (0.0, "FORWARD"),
        (-1.99, "FORWARD"),
        (-2.0, "LEFT"),
    ],
)
def test_command_rule(final_x: float, command: str) -> None:
    traj = np.zeros((7, 3))
    traj[-1, 0] = final_x
    assert command_from_trajectory(traj) == command


def test_sample_command_follows_its_gt_trajectory(sample: dict[str, torch.Tensor | str]) -> None:
    gt = sample["gt_trajectory"]
    assert isinstance(gt, torch.Tensor)
    assert sample["command"] == command_from_trajectory(gt.numpy())
    np.testing.assert_allclose(gt[0].numpy(), 0.0, atol=1e-6)
    assert float(gt[-1, 1]) > 0  # driving forward


angles = st.floats(-3.0, 3.0)
pose_vecs = st.tuples(
    st.floats(-50, 50), st.floats(-50, 50), st.floats(-5, 5), angles, st.floats(-1.5, 1.5), angles
)


@settings(max_examples=60, deadline=None)
@given(pose_vecs)
def test_pose_vec_mat_round_trip(vec: tuple[float, ...]) -> None:
    v = torch.tensor(vec, dtype=torch.float64)
    mat = pose_vec2mat(v)
    rot = mat[:3, :3]
    torch.testing.assert_close(rot @ rot.T, torch.eye(3, dtype=torch.float64))
    torch.testing.assert_close(mat2pose_vec(mat), v, atol=1e-9, rtol=0)
    torch.testing.assert_close(pose_vec2mat(mat2pose_vec(mat)), mat)


def test_egomotion_is_inverse_next_pose_times_pose(sample: dict[str, torch.Tensor | str]) -> None:
    motion = sample["future_egomotion"]
    gt = sample["gt_trajectory"]
    assert isinstance(motion, torch.Tensor) and isinstance(gt, torch.Tensor)
    # M_t maps ego_t coordinates into ego_{t+1}; its inverse holds ego_{t+1}'s origin in ego_t.
    next_in_present = torch.linalg.inv(pose_vec2mat(motion[S - 1].double()))[:3, 3]
    torch.testing.assert_close(next_in_present[0].float(), gt[1, 1], atol=1e-4, rtol=0)
    torch.testing.assert_close(next_in_present[1].float(), -gt[1, 0], atol=1e-4, rtol=0)
    a, b = planar_pose_matrix(1.0, 2.0, 0.3), planar_pose_matrix(4.0, 1.0, 0.5)
    vec = mat2pose_vec(torch.from_numpy(invert_rigid(b) @ a))
    torch.testing.assert_close(vec[5], torch.tensor(-0.2, dtype=torch.float64))


def test_save_load_round_trip(tmp_path: Path, sample: dict[str, torch.Tensor | str]) -> None:
    path = tmp_path / "scene.safetensors"
    save_scene(sample, path)
    loaded = load_scene(path)
    assert set(loaded) == set(sample)
    for key, value in sample.items():
        if isinstance(value, torch.Tensor):
            assert torch.equal(value, loaded[key]), key  # type: ignore[arg-type]
        else:
            assert loaded[key] == value


def test_load_scene_errors(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="does not exist"):
        load_scene(tmp_path / "missing.safetensors")
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a safetensors file")
    with pytest.raises(DataError):
        load_scene(bad)
    other = tmp_path / "other.safetensors"
    from safetensors.torch import save_file

    save_file({"x": torch.zeros(1)}, str(other), metadata={"strings": json.dumps({})})
    with pytest.raises(DataError, match="format"):
        load_scene(other)


def test_collate_stacks_and_keeps_commands(sample: dict[str, torch.Tensor | str]) -> None:
    other = SyntheticDataset(TINY, 4, seed=7)[2]
    batch = collate([sample, other])
    assert batch["image"].shape == (2, S, N, 3, 64, 128)  # type: ignore[union-attr]
    assert batch["command"] == [sample["command"], other["command"]]
    with pytest.raises(DataError):
        collate([])
    with pytest.raises(DataError):
        collate([sample, {"image": sample["image"]}])


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="whole cells"):
        SceneConfig(x_bound=(-24.0, 24.0, 0.7))
    with pytest.raises(ConfigError, match="past_frames"):
        SceneConfig(past_frames=0)
    with pytest.raises(ConfigError, match="crop"):
        SceneConfig(top_crop=20)
    with pytest.raises(ConfigError, match="unknown camera"):
        build_rig(("CAM_TOP",), TINY.image_geometry())
    official = SceneConfig.official()
    assert official.bev_grid().nx == 200 and official.bev_grid().first_centre[0] == -49.75
    k = build_rig(("CAM_FRONT",), official.image_geometry()).intrinsics[0]
    assert k[1, 2] == pytest.approx(450 * 0.3 - 46) and k[0, 2] == pytest.approx(800 * 0.3)


@pytest.mark.slow
def test_official_preset_shapes() -> None:
    s = SyntheticDataset(SceneConfig.official(), 1, seed=0)[0]
    assert s["image"].shape == (3, 6, 3, 224, 480)  # type: ignore[union-attr]
    assert s["segmentation"].shape == (9, 1, 200, 200)  # type: ignore[union-attr]
    assert s["hdmap"].shape == (2, 200, 200)  # type: ignore[union-attr]


def test_shipped_sample_scene_is_a_fresh_render() -> None:
    # The tiny model's sample scene is validation sample 0 (seed 1): a generator change that
    # moved it would silently change every figure computed on it.
    from sad_deploy.sad.config import SADConfig
    from sad_deploy.train.cache import scene_config_for

    path = Path(__file__).resolve().parents[1] / "models" / "tiny" / "sample_scene.safetensors"
    shipped = load_scene(path)
    fresh = SyntheticDataset(scene_config_for(SADConfig.load("tiny")), 1, seed=1)[0]
    assert set(fresh) == set(shipped)
    for key, value in fresh.items():
        twin = shipped[key]
        if isinstance(value, torch.Tensor):
            assert isinstance(twin, torch.Tensor) and torch.equal(value, twin), key
        else:
            assert value == twin, key
