"""The torch SAD model at the tiny config, configs, and checkpoint loading."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from sad_deploy.errors import CheckpointError, ConfigError
from sad_deploy.sad import SAD, SADConfig, build_model, load_checkpoint, save_checkpoint
from tests.official_ref import SpikeRecorder


def _inputs(cfg: SADConfig, batch: int, seed: int = 0) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    h, w = cfg.image.final_dim
    s, n = cfg.time_receptive_field, len(cfg.image.names)
    image = torch.randn(batch, s, n, 3, h, w, generator=g)
    k = torch.tensor([[w * 0.6, 0.0, w / 2], [0.0, w * 0.6, h / 2], [0.0, 0.0, 1.0]])
    intrinsics = k.expand(batch, s, n, 3, 3).clone()
    extrinsics = torch.eye(4).expand(batch, s, n, 4, 4).clone()
    yaws = torch.tensor([55.0, 0.0, -55.0, 110.0, 180.0, -110.0]).deg2rad()
    cam_to_ego = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    for i, yaw in enumerate(yaws):
        rz = torch.tensor(
            [[yaw.cos(), -yaw.sin(), 0.0], [yaw.sin(), yaw.cos(), 0.0], [0.0, 0.0, 1.0]]
        )
        extrinsics[:, :, i, :3, :3] = rz @ cam_to_ego
        extrinsics[:, :, i, :3, 3] = torch.tensor([1.0, 0.0, 1.5])
    ego = torch.zeros(batch, s + cfg.n_future_frames, 6)
    ego[..., 0] = 2.0 + 0.1 * torch.rand(batch, s + cfg.n_future_frames, generator=g)
    return image, intrinsics, extrinsics, ego


def _plan_inputs(cfg: SADConfig, out: dict, batch: int, seed: int = 0) -> tuple:
    g = torch.Generator().manual_seed(seed)
    n_f, s = cfg.n_future_frames, cfg.time_receptive_field
    trajs = torch.randn(batch, cfg.planning.sample_num, n_f, 3, generator=g).cumsum(2)
    gt = torch.randn(batch, n_f, 3, generator=g).cumsum(1)
    seg = out["segmentation"].argmax(2) | out["pedestrian"].argmax(2)
    commands = ["LEFT", "RIGHT", "FORWARD"][:batch]
    # Past ego motion (B, S, 6), read only by the ego-motion prior of the tiny config.
    ego = torch.randn(batch, s, 6, generator=g) * 0.1
    return (
        out["cam_front"],
        trajs,
        gt,
        out["costvolume"][:, s:],
        seg[:, s:].bool(),
        out["hdmap"],
        commands,
        torch.zeros(batch, 2),
        ego,
    )


@pytest.fixture(scope="module")
def tiny() -> SAD:
    torch.manual_seed(0)
    model = build_model("tiny")
    # Fresh BN statistics make the stem silent; spread them so the spiking layers are exercised.
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_var.fill_(0.05)
    return model


@torch.no_grad()
def test_output_shapes_and_binary_spikes(tiny: SAD) -> None:
    cfg = tiny.cfg
    recorder = SpikeRecorder(tiny)
    try:
        out = tiny(*_inputs(cfg, 1))
        _, final = tiny.planning(*_plan_inputs(cfg, out, 1))
    finally:
        recorder.close()
    h8, w8 = cfg.feature_size
    x, y, _ = cfg.bev_dimension
    assert out["depth_prediction"].shape == (1, 3, 6, cfg.depth_bins, h8, w8)
    assert out["cam_front"].shape == (1, cfg.encoder.out_channels, h8, w8)
    assert out["segmentation"].shape == (1, 9, 2, x, y)
    assert out["pedestrian"].shape == (1, 9, 2, x, y)
    assert out["hdmap"].shape == (1, 4, x, y)
    assert out["costvolume"].shape == (1, 9, x, y)
    assert final.shape == (1, cfg.n_future_frames, 3)
    assert recorder.binary
    assert len(recorder.calls) >= 80  # every LIF and Heaviside layer fired at least once


@torch.no_grad()
def test_deterministic_and_batch_equals_single_samples(tiny: SAD) -> None:
    cfg = tiny.cfg
    batch = _inputs(cfg, 2, seed=3)
    out2 = tiny(*batch)
    plan2 = tiny.planning.plan(*_plan_inputs(cfg, out2, 2)[:2], *_plan_inputs(cfg, out2, 2)[3:])
    again = tiny(*batch)
    for key in ("segmentation", "hdmap", "costvolume", "cam_front"):
        assert torch.equal(out2[key], again[key])
    for i in range(2):
        single = tiny(*(t[i : i + 1] for t in batch))
        for key in ("segmentation", "pedestrian", "hdmap", "costvolume", "depth_prediction"):
            torch.testing.assert_close(single[key], out2[key][i : i + 1], rtol=1e-4, atol=1e-4)
        args = _plan_inputs(cfg, out2, 2)
        one = tiny.planning.plan(
            args[0][i : i + 1],
            args[1][i : i + 1],
            args[3][i : i + 1],
            args[4][i : i + 1],
            args[5][i : i + 1],
            [args[6][i]],
            args[7][i : i + 1],
            args[8][i : i + 1],
        )
        torch.testing.assert_close(
            one.final_traj, plan2.final_traj[i : i + 1], rtol=1e-4, atol=1e-4
        )


def test_gradients_flow_through_the_surrogates(tiny: SAD) -> None:
    tiny.train()
    try:
        tiny.zero_grad()
        out = tiny(*_inputs(tiny.cfg, 1, seed=5))
        loss = out["segmentation"].square().mean() + out["costvolume"].mean()
        loss.backward()
    finally:
        tiny.eval()
    stem = tiny.encoder.patch_embed.ConvBlock1_1[0].conv1[0][0].weight.grad
    trunk = tiny.future_prediction.layer1[0].conv1.weight.grad
    assert stem is not None and stem.abs().sum() > 0
    assert trunk is not None and trunk.abs().sum() > 0


def test_official_module_tree_matches_the_official_state_dict(shared_dir: Path) -> None:
    entries = json.loads((shared_dir / "reference" / "sad_official_state_dict.json").read_text())
    model = SAD(SADConfig.load("official"))  # parameters only: no forward at full size
    ours = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    theirs = {e["key"]: tuple(e["shape"]) for e in entries}
    assert len(theirs) == 673
    assert ours == theirs


GEOMETRY = ("frustum", "bev_", "planning.cost_function.")


def _official_like_state(model: SAD) -> dict[str, torch.Tensor]:
    """Random weights; geometry buffers as a checkpoint of the same config would hold them."""
    return {
        k: v.clone() if k.startswith(GEOMETRY) else torch.randn_like(v.float()).to(v.dtype)
        for k, v in model.state_dict().items()
    }


def test_lightning_checkpoint_loads_strictly(tmp_path: Path) -> None:
    model = build_model("tiny")
    state = _official_like_state(model)
    ckpt = {"state_dict": {f"model.{k}": v for k, v in state.items()}, "epoch": 3}
    ckpt["state_dict"]["model.segmentation_weight"] = torch.tensor(0.1)
    path = tmp_path / "lightning.ckpt"
    torch.save(ckpt, path)
    dropped = load_checkpoint(model, path)
    assert dropped == ["model.segmentation_weight"]
    key = "decoder.layer1.0.conv1.weight"
    assert torch.equal(model.state_dict()[key], state[key])


def test_checkpoint_errors_list_the_bad_keys(tmp_path: Path) -> None:
    model = build_model("tiny")
    state = _official_like_state(model)
    del state["decoder.layer1.0.conv1.weight"]
    state["decoder.bogus.weight"] = torch.zeros(1)
    state["encoder.head_lif_weight"] = torch.zeros(1)
    state["planning.decoder.1.bias"] = torch.zeros(5)
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(model, state)
    msg = str(err.value)
    assert "missing keys: decoder.layer1.0.conv1.weight" in msg
    assert (
        "decoder.bogus.weight" in msg and "mis-shaped" in msg and "planning.decoder.1.bias" in msg
    )
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_checkpoint(model, tmp_path / "absent.pt")


def test_safetensors_round_trip(tmp_path: Path) -> None:
    a, b = build_model("tiny"), build_model("tiny")
    save_checkpoint(a, tmp_path / "w.safetensors")
    load_checkpoint(b, tmp_path / "w.safetensors")
    for k, v in a.state_dict().items():
        assert torch.equal(v, b.state_dict()[k])


def test_configs_load_validate_and_round_trip(tmp_path: Path) -> None:
    official = SADConfig.load("official")
    assert official.image.final_dim == (224, 480) and official.bev_dimension == (200, 200, 1)
    assert official.depth_bins == 48 and official.planning.sample_num == 1800
    path = tmp_path / "c.yaml"
    path.write_text(official.to_yaml())
    assert SADConfig.load(path) == official
    bad = official.model_dump(by_alias=True)
    bad["image"]["final_dim"] = (100, 200)
    with pytest.raises(ConfigError, match="multiples of 16"):
        SADConfig.from_dict(bad)
    with pytest.raises(ConfigError, match=r"lift\.discount"):
        SADConfig.from_dict({"lift": {"discount": 2.0}})
    with pytest.raises(ConfigError, match="unknown model config"):
        SADConfig.load("nope")


def test_official_yacs_yaml_converts(tmp_path: Path) -> None:
    path = tmp_path / "Planning.yml"
    path.write_text(
        "TIME_RECEPTIVE_FIELD: 3\nN_FUTURE_FRAMES: 6\n"
        "MODEL:\n  TEMPORAL_MODEL:\n    NAME: identity\n"
        "  BN_MOMENTUM: 0.05\nINSTANCE_SEG:\n  ENABLED: False\nPLANNING:\n  SAMPLE_NUM: 1800\n"
        "COST_FUNCTION:\n  SAFETY: 1.\n"
    )
    converted = SADConfig.from_official_yaml(path)
    assert converted.model_dump(exclude={"name"}) == SADConfig.load("official").model_dump(
        exclude={"name"}
    )
    path.write_text("MODEL:\n  TEMPORAL_MODEL:\n    NAME: temporal_block\n")
    with pytest.raises(ConfigError, match="identity"):
        SADConfig.from_official_yaml(path)


def test_state_dict_synthesized_from_the_official_key_list_loads_strictly(shared_dir: Path) -> None:
    entries = json.loads((shared_dir / "reference" / "sad_official_state_dict.json").read_text())
    model = SAD(SADConfig.load("official"))
    own = model.state_dict()
    g = torch.Generator().manual_seed(0)
    state = {}
    for e in entries:
        key, shape = e["key"], tuple(e["shape"])
        if key.startswith(GEOMETRY):  # derived from the config, identical in any checkpoint of it
            state[key] = own[key].clone()
        elif e["dtype"] == "int64":
            state[key] = torch.tensor(1000, dtype=torch.int64).reshape(shape)
        else:
            state[key] = torch.randn(shape, generator=g)
    ckpt = {"state_dict": {f"model.{k}": v for k, v in state.items()}}
    load_checkpoint(model, ckpt["state_dict"], strict=True)
    key = "future_prediction.layer2.1.conv1.weight"
    assert torch.equal(model.state_dict()[key], state[key])
