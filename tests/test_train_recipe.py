"""The training recipe's planning deviations: dense cost-volume target, oracle refinement."""

from __future__ import annotations

import math

import pytest
import torch

from sad_deploy.data.synthetic import collate
from sad_deploy.errors import ConfigError, DataError
from sad_deploy.sad import build_model
from sad_deploy.train.cache import CachedDataset, scene_config_for
from sad_deploy.train.losses import cost_volume_loss, cost_volume_target
from sad_deploy.train.schedule import (
    LossRecipe,
    TrainConfig,
    forward_batch,
    gt_cost_cells,
    oracle_candidates,
    planning_task_loss,
)
from sad_deploy.train.trainer import init_weights
from tests.test_train import flushed, one_thread, small_config  # noqa: F401 (autouse fixtures)


@pytest.fixture(scope="module")
def sample_batch() -> dict[str, torch.Tensor | list[str]]:
    data = CachedDataset(scene_config_for(small_config()), 1, seed=5, progress=False)
    return collate([data[0]])


def _tensor(batch: dict[str, torch.Tensor | list[str]], key: str) -> torch.Tensor:
    value = batch[key]
    assert isinstance(value, torch.Tensor)
    return value


def test_cost_volume_target_hand_values() -> None:
    cells = torch.tensor([[[2, 2], [0, 4]]])  # (B=1, T=2, 2)
    target = cost_volume_target(cells, (5, 5), torch.tensor([1.0, 0.5]), radius=2.0)
    assert target.shape == (1, 2, 5, 5)
    assert float(target[0, 0, 2, 2]) == 0.0
    assert math.isclose(float(target[0, 0, 3, 2]), 0.5)  # one row = 1 m
    assert math.isclose(float(target[0, 0, 2, 3]), 0.25)  # one column = 0.5 m
    assert float(target[0, 0, 0, 0]) == 1.0  # sqrt(4 + 1) m / 2 m, clamped
    assert float(target[0, 1, 0, 4]) == 0.0
    with pytest.raises(ConfigError, match="radius"):
        cost_volume_target(cells, (5, 5), torch.tensor([1.0, 1.0]), radius=0.0)


def test_cost_volume_loss_is_zero_at_its_target_and_reaches_every_cell() -> None:
    cells = torch.tensor([[[1, 3]]])
    size = torch.tensor([1.0, 1.0])
    target = cost_volume_target(cells, (6, 6), size, 3.0)
    assert float(cost_volume_loss(target, cells, size, 3.0)) == 0.0
    volume = torch.full((1, 1, 6, 6), -5.0, requires_grad=True)  # all below the cost clamp
    loss = cost_volume_loss(volume, cells, size, 3.0)
    loss.backward()
    assert volume.grad is not None
    assert bool((volume.grad < 0).all())  # every cell is pushed up towards its target
    # The cells on the path weigh 10x those far from it.
    assert math.isclose(
        float(volume.grad[0, 0, 1, 3] / volume.grad[0, 0, 5, 0]), 10.0, rel_tol=1e-5
    )
    with pytest.raises(DataError, match="gt cells"):
        cost_volume_loss(volume, cells[:, :, :1], size, 3.0)


def test_gt_cells_are_where_the_cost_function_reads_the_gt(
    sample_batch: dict[str, torch.Tensor | list[str]],
) -> None:
    model = build_model(small_config())
    cells, size = gt_cost_cells(model, sample_batch)
    gt = _tensor(sample_batch, "gt_trajectory")[:, 1:, :2]
    assert cells.shape == (1, gt.shape[1], 2)
    grid = model.planning.cost_function.costvolume.grid
    t, h, w = gt.shape[1], grid.nx, grid.ny
    # A volume that is 1 everywhere except at those cells costs the gt nothing ...
    volume = torch.ones((1, t, h, w))
    volume[0, torch.arange(t), cells[0, :, 0], cells[0, :, 1]] = 0.0
    mirrored = gt * torch.tensor([-1.0, 1.0])
    term = model.planning.cost_function.costvolume
    assert float(term(mirrored[:, None], volume).sum()) == 0.0
    # ... and the dense target is exactly 0 there.
    target = cost_volume_target(cells, (h, w), size, 4.0)
    assert float(target[0, torch.arange(t), cells[0, :, 0], cells[0, :, 1]].sum()) == 0.0


def test_oracle_candidate_is_the_nearest_commanded_sample(
    sample_batch: dict[str, torch.Tensor | list[str]],
) -> None:
    model = build_model(small_config())
    head = model.planning
    batch = dict(sample_batch)
    trajs = _tensor(batch, "sample_trajectory").clone()
    gt = _tensor(batch, "gt_trajectory")
    command = str(batch["command"][0])
    block = head.commands.index(command) * head.num
    trajs[0, block + 1, 1:] = gt[0, 1:] + 0.01  # a near-copy of the gt inside the block
    batch["sample_trajectory"] = trajs
    best = oracle_candidates(model, batch)
    assert torch.equal(best[0], trajs[0, block + 1, 1:])
    errors = (trajs[0, block : block + head.num, 1:, :2] - gt[0, 1:, :2]).norm(dim=-1).mean(-1)
    assert float(errors.min()) == float(errors[1])


def test_recipe_adds_the_cost_volume_term_and_oracle_imitation(
    sample_batch: dict[str, torch.Tensor | list[str]],
) -> None:
    torch.manual_seed(0)
    model = build_model(small_config()).train()
    init_weights(model)
    output = forward_batch(model, sample_batch)
    plain = planning_task_loss(model, output, sample_batch, 0.0)
    recipe = LossRecipe(margin_weight=0.0, costvolume_weight=2.0, costvolume_radius=3.0)
    with_volume = planning_task_loss(model, output, sample_batch, 0.0, recipe)
    volume = output["costvolume"]
    assert volume is not None
    cells, size = gt_cost_cells(model, sample_batch)
    term = cost_volume_loss(volume[:, model.receptive_field :], cells, size, 3.0)
    assert torch.allclose(with_volume, plain + 2.0 * term)
    oracle = LossRecipe(margin_weight=0.0, oracle_refine=True, costvolume_weight=1.0)
    loss = planning_task_loss(model, output, sample_batch, 0.0, oracle)
    loss.backward()
    touched = {
        n.split(".")[0]
        for n, p in model.named_parameters()
        if p.grad is not None and bool(p.grad.abs().sum() > 0)
    }
    assert "planning" in touched  # the SGRU learns from the oracle candidate
    assert touched - {"planning"}  # the cost volume's network gets the dense term


def test_train_config_carries_the_recipe() -> None:
    config = TrainConfig(costvolume_weight=1.5, oracle_refine=True, vehicle_weight=8.0)
    recipe = config.loss_recipe()
    assert (recipe.costvolume_weight, recipe.oracle_refine, recipe.vehicle_weight) == (
        1.5,
        True,
        8.0,
    )
    assert TrainConfig().loss_recipe() == LossRecipe()  # defaults: the official loss


def test_training_command_overrides_recipe_fields() -> None:
    from tests.scripts_loader import load_script

    script = load_script("train_tiny")
    default = script.build_config(script.parse_args([]))
    assert default.costvolume_weight == script.RECIPE["costvolume_weight"]
    args = ["--costvolume-weight", "3", "--costvolume-radius", "10", "--init-from", "w.st"]
    tuned = script.build_config(script.parse_args([*args, "--stages", "planning:1:1e-3"]))
    assert (tuned.costvolume_weight, tuned.costvolume_radius) == (3.0, 10.0)
    assert tuned.margin_weight == script.RECIPE["margin_weight"]  # not overridden: the recipe's
    assert tuned.init_from == "w.st" and [s.name for s in tuned.stages] == ["planning"]
    official = script.build_config(script.parse_args(["--official", "--margin-weight", "0.1"]))
    assert official.margin_weight == 0.1 and official.costvolume_weight == 0.0
    assert not default.zero_residual and default.oracle_refine is True
    fine_tune = script.build_config(script.parse_args(["--zero-residual", "--no-oracle-refine"]))
    assert fine_tune.zero_residual and fine_tune.oracle_refine is False
    assert not default.depth_supervision and not official.depth_supervision
    weighted = script.build_config(script.parse_args(["--vehicle-weight", "3"]))
    assert (
        weighted.vehicle_weight == 3.0 and default.vehicle_weight == script.RECIPE["vehicle_weight"]
    )
    depth = script.build_config(script.parse_args(["--depth-supervision"]))
    assert depth.depth_supervision is True and depth.oracle_refine is True


def test_zero_residual_restarts_the_refinement_from_the_selection() -> None:
    from sad_deploy.train.trainer import _zero_residual

    model = build_model(small_config())
    last = model.planning.decoder[-1]
    assert isinstance(last, torch.nn.Linear)
    with torch.no_grad():  # weights of a head trained without the residual: absolute points
        last.weight.fill_(1.0)
    _zero_residual(model)
    assert not last.weight.any() and not last.bias.any()
    cfg = small_config()
    absolute = cfg.planning.model_copy(update={"residual_refine": False})
    with pytest.raises(ConfigError, match="residual_refine"):
        _zero_residual(build_model(cfg.model_copy(update={"planning": absolute})))
