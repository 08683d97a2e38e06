"""Training loop, schedule, checkpoint resumption, data order and evaluation on a shrunken SAD."""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Mapping
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from sad_deploy.data.synthetic import collate
from sad_deploy.denormals import flushed_denormals
from sad_deploy.errors import ConfigError
from sad_deploy.sad import SADConfig, build_model
from sad_deploy.train.cache import CachedDataset, scene_config_for
from sad_deploy.train.evaluate import (
    constant_turn_trajectory,
    constant_velocity_trajectory,
    evaluate,
)
from sad_deploy.train.losses import UncertaintyWeighting, trajectory_l1_loss
from sad_deploy.train.schedule import (
    STAGE_LOSSES,
    StageConfig,
    TrainConfig,
    forward_batch,
    gt_occupancy,
    past_egomotion,
    planning_task_loss,
    task_losses,
)
from sad_deploy.train.trainer import Run, epoch_order, init_weights, train


@pytest.fixture(autouse=True)
def flushed() -> Iterator[None]:
    """Decaying membranes produce denormals, ~100x slower; scoped, as hypothesis needs them."""
    with flushed_denormals():
        yield


def small_config() -> SADConfig:
    """The tiny model at half width: 2 cameras, 48 x 96 images, 32 x 32 BEV, 30 candidates."""
    cfg = SADConfig.load("tiny")
    image = cfg.image.model_copy(
        update={
            "final_dim": (48, 96),
            "resize_scale": 0.06,
            "top_crop": 6,
            "names": ("CAM_FRONT_LEFT", "CAM_FRONT"),
        }
    )
    bounds = {"x_bound": (-16.0, 16.0, 1.0), "y_bound": (-16.0, 16.0, 1.0)}
    lift = cfg.lift.model_copy(update={**bounds, "d_bound": (2.0, 34.0, 4.0)})
    encoder = cfg.encoder.model_copy(
        update={
            "out_channels": 16,
            "stem_dims": (4, 8, 16, 32),
            "head_hidden": 8,
            "repeat_t": 2,
        }
    )
    decoder = cfg.decoder.model_copy(update={"widths": (8, 16, 32)})
    future = cfg.future.model_copy(update={"hidden": 24})
    update = {
        "name": "small",
        "image": image,
        "lift": lift,
        "encoder": encoder,
        "decoder": decoder,
        "future": future,
    }
    small = cfg.model_copy(update={**update, "time_receptive_field": 2})
    planning = cfg.planning.model_copy(
        update={"sample_num": 30, "gru_state_size": small.derived_gru_state_size}
    )
    return SADConfig.from_dict(small.model_copy(update={"planning": planning}).model_dump())


@pytest.fixture(autouse=True)
def one_thread() -> Iterator[None]:
    """One torch thread: on the shared 2-core machine two threads run several times slower."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def small_yaml(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("cfg") / "small.yaml"
    path.write_text(small_config().to_yaml())
    return path


@pytest.fixture(scope="module")
def small_data() -> CachedDataset:
    return CachedDataset(scene_config_for(small_config()), 2, seed=3, progress=False)


def test_training_steps_reduce_the_loss(small_data: CachedDataset) -> None:
    torch.manual_seed(0)
    model = build_model(small_config()).train()
    init_weights(model)
    weighting = UncertaintyWeighting()
    params = list(model.parameters()) + list(weighting.parameters())
    optimizer = torch.optim.Adam([p for p in params if p.requires_grad], lr=1e-3)
    batch = collate([small_data[0]])
    totals = []
    for _ in range(5):  # the training script's margin weight: the official 0.5 is ~100x larger
        losses, _ = task_losses(model, batch, STAGE_LOSSES["planning"], margin_weight=0.01)
        total = weighting(losses)
        optimizer.zero_grad()
        total.backward()
        optimizer.step()
        totals.append(float(total.detach()))
    assert set(losses) == {"segmentation", "pedestrian", "hdmap", "planning"}
    assert all(math.isfinite(t) for t in totals)
    assert totals[-1] < 0.9 * totals[0]


def test_init_weights_lets_spikes_flow(small_data: CachedDataset) -> None:
    from sad_deploy.sad.neurons import LIF

    torch.manual_seed(0)
    model = build_model(small_config()).train()
    init_weights(model)
    rates: list[float] = []
    hooks = [
        m.register_forward_hook(lambda _m, _i, out: rates.append(float(out[0].float().mean())))
        for m in model.modules()
        if isinstance(m, LIF)
    ]
    with torch.no_grad():
        task_losses(model, collate([small_data[0]]), STAGE_LOSSES["perception"])
    for h in hooks:
        h.remove()
    # A few calls on the tiny 1x2 planning maps may stay silent; the full tiny model has none.
    assert rates and sum(r > 0 for r in rates) / len(rates) > 0.8


def _config(small_yaml: Path, cache: Path) -> TrainConfig:
    return TrainConfig(
        model=str(small_yaml),
        n_train=2,
        cache_dir=str(cache),
        threads=1,
        vehicle_density=4.0,
        imitation_warmup=True,
        margin_weight=0.05,
        stages=(
            StageConfig(name="perception", epochs=2, lr=1e-3),
            StageConfig(name="planning", epochs=1, lr=1e-3),
        ),
    )


@pytest.mark.slow
def test_resume_gives_the_same_state(small_yaml: Path, tmp_path: Path) -> None:
    config = _config(small_yaml, tmp_path / "cache")
    straight = load_file(str(train(config, tmp_path / "a")))
    train(config, tmp_path / "b", max_epochs=1)
    state = json.loads((tmp_path / "b" / "checkpoints" / "state.json").read_text())
    assert (state["stage_index"], state["epoch"], state["step"]) == (0, 1, 2)
    resumed = load_file(str(train(config, tmp_path / "b", resume=True)))
    assert straight.keys() == resumed.keys()
    for key, value in straight.items():
        assert torch.equal(value, resumed[key]), key
    a_state = json.loads((tmp_path / "a" / "checkpoints" / "state.json").read_text())
    b_state = json.loads((tmp_path / "b" / "checkpoints" / "state.json").read_text())
    assert a_state["history"] == b_state["history"]  # same per-epoch mean losses
    assert b_state["stage_index"] == 2 and b_state["step"] == 6


@pytest.mark.slow
def test_resume_refuses_another_config(small_yaml: Path, tmp_path: Path) -> None:
    config = _config(small_yaml, tmp_path / "cache")
    train(config, tmp_path / "run", max_epochs=1)
    other = config.model_copy(update={"seed": 7})
    with pytest.raises(ConfigError, match="different TrainConfig"):
        train(other, tmp_path / "run", resume=True)


def test_data_order_is_deterministic() -> None:
    first = epoch_order(50, seed=0, stage=1, epoch=2)
    assert first == epoch_order(50, seed=0, stage=1, epoch=2)
    assert sorted(first) == list(range(50))
    assert first != epoch_order(50, seed=0, stage=1, epoch=3)
    assert first != epoch_order(50, seed=1, stage=1, epoch=2)


def test_cache_reads_back_the_generated_samples(tmp_path: Path) -> None:
    scenes = scene_config_for(small_config())
    on_disk = CachedDataset(scenes, 2, seed=5, cache_dir=tmp_path, progress=False)
    in_memory = CachedDataset(scenes, 2, seed=5, progress=False)
    for i in range(2):
        a, b = on_disk[i], in_memory[i]
        assert a.keys() == b.keys()
        for key, value in a.items():
            other = b[key]
            if isinstance(value, torch.Tensor) and isinstance(other, torch.Tensor):
                assert torch.equal(value, other), key
            else:
                assert value == other, key


def test_unknown_stage_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="unknown training stage"):
        TrainConfig(stages=(StageConfig(name="warmup", epochs=1, lr=1e-3),)).check()


def test_evaluate_returns_every_metric(small_data: CachedDataset) -> None:
    model = build_model(small_config())
    metrics = evaluate(model, small_data)
    for name in ("vehicle", "pedestrian", "drivable", "lane"):
        assert 0.0 <= metrics[f"iou_{name}"] <= 1.0
    for prefix in ("plan", "cv", "ctrv"):
        for k in (1, 2, 3):
            for score in ("L2", "obj_col", "obj_box_col"):
                assert math.isfinite(metrics[f"{prefix}_{score}_{k}s"])
    assert metrics["n_samples"] == 2.0
    assert metrics["iou_vehicle_present"] >= 0.0


def test_ego_motion_baselines() -> None:
    # Previous frame 2 m behind and yawed by -0.1 rad: speed 2 m/step, turning left at 0.1/step.
    motion = torch.zeros(1, 9, 6)
    motion[0, 1, 0] = -2.0 * math.cos(0.05)
    motion[0, 1, 1] = 2.0 * math.sin(0.05)
    motion[0, 1, 5] = -0.1
    cv = constant_velocity_trajectory(motion, 3, 6)
    assert torch.allclose(cv[0, :, 1], 2.0 * torch.arange(1, 7).float(), atol=1e-5)
    assert torch.allclose(cv[0, :, 0], torch.zeros(6), atol=1e-6)
    ctrv = constant_turn_trajectory(motion, 3, 6)
    assert ctrv[0, 0, 0] < 0 and (ctrv[0, 1:, 0] < ctrv[0, :-1, 0]).all()  # drifting left
    step = (ctrv[0, 1:, :2] - ctrv[0, :-1, :2]).norm(dim=-1)
    assert torch.allclose(step, torch.full((5,), 2.0), atol=1e-4)


def _field(batch: Mapping[str, torch.Tensor | list[str]], key: str) -> torch.Tensor:
    value = batch[key]
    assert isinstance(value, torch.Tensor)
    return value


def test_margin_weight_recombines_the_official_planning_loss(small_data: CachedDataset) -> None:
    torch.manual_seed(0)
    model = build_model(small_config()).train()
    init_weights(model)
    batch = collate([small_data[0]])
    output = forward_batch(model, batch)
    official = planning_task_loss(model, output, batch)
    assert torch.equal(official, planning_task_loss(model, output, batch, 0.5))
    imitation = planning_task_loss(model, output, batch, 0.0)
    n_present = model.receptive_field
    cam_front, cost_volume = output["cam_front"], output["costvolume"]
    assert cam_front is not None and cost_volume is not None
    gt = _field(batch, "gt_trajectory")[:, 1:]
    _, final = model.planning(
        cam_front.detach(),
        _field(batch, "sample_trajectory")[:, :, 1:],
        gt,
        cost_volume[:, n_present:],
        gt_occupancy(batch, n_present),
        _field(batch, "hdmap").float(),
        [str(c) for c in batch["command"]],
        _field(batch, "target_point"),
        egomotion=past_egomotion(model, batch),
    )
    assert torch.allclose(imitation, trajectory_l1_loss(final, gt))
    margin = 2.0 * (official - imitation)
    assert float(margin.detach()) >= 0.0
    heavy = planning_task_loss(model, output, batch, 1.0)
    assert torch.allclose(heavy, imitation + margin, rtol=1e-5)


def test_imitation_warmup_trains_only_the_planning_head(small_data: CachedDataset) -> None:
    torch.manual_seed(0)
    model = build_model(small_config()).train()
    init_weights(model)
    batch = collate([small_data[0]])
    plain, _ = task_losses(model, batch, STAGE_LOSSES["perception"])
    assert "planning" not in plain
    losses, _ = task_losses(model, batch, STAGE_LOSSES["perception"], imitation_warmup=True)
    losses["planning"].backward()
    touched = {
        n.split(".")[0]
        for n, p in model.named_parameters()
        if p.grad is not None and bool(p.grad.abs().sum() > 0)
    }
    assert touched == {"planning"}  # cam_front is detached: the encoder gets nothing


def test_planning_lr_scale_and_clip_selection(tmp_path: Path) -> None:
    config = TrainConfig(model="tiny", planning_lr_scale=20.0, clip_uncertainty=False)
    run = Run(config, tmp_path)
    optimizer = run.new_optimizer(StageConfig(name="planning", epochs=1, lr=1e-3))
    scales = sorted(g["lr_scale"] for g in optimizer.param_groups)
    assert scales == [1.0, 20.0]
    head = {id(p) for p in run.model.planning.parameters()}
    scaled = next(g for g in optimizer.param_groups if g["lr_scale"] == 20.0)
    assert {id(p) for p in scaled["params"]} == head
    weights = {id(p) for p in run.weighting.parameters()}
    assert not weights & {id(p) for p in run.clipped_parameters()}
    official = Run(TrainConfig(model="tiny"), tmp_path)  # official: the scalars are clipped too
    official_weights = {id(p) for p in official.weighting.parameters()}
    assert official_weights <= {id(p) for p in official.clipped_parameters()}


def test_init_from_starts_at_the_given_weights(small_yaml: Path, tmp_path: Path) -> None:
    from sad_deploy.sad import save_checkpoint

    torch.manual_seed(3)
    source = build_model(small_config())
    init_weights(source)
    save_checkpoint(source.eval(), tmp_path / "init.safetensors", {})
    config = TrainConfig(
        model=str(small_yaml),
        n_train=1,
        threads=1,
        init_from=str(tmp_path / "init.safetensors"),
        stages=(StageConfig(name="perception", epochs=0, lr=1e-3),),  # no step: weights kept
    )
    out = load_file(str(train(config, tmp_path / "run")))
    expected = load_file(str(tmp_path / "init.safetensors"))
    assert out.keys() == expected.keys()
    assert all(torch.equal(out[k], expected[k]) for k in out)


def test_evaluate_module_runs_without_a_runpy_warning() -> None:
    import subprocess
    import sys

    import sad_deploy.train as package

    assert all(getattr(package, name) is not None for name in package.__all__)
    cmd = [sys.executable, "-W", "error::RuntimeWarning", "-m", "sad_deploy.train.evaluate", "-h"]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    assert "--weights" in done.stdout
