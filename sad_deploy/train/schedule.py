"""The three-stage SAD training schedule and the per-stage loss of one batch.

Stages, as the official ``scripts/train_*.sh`` run them (one network here, so the frame count of
the model never changes; a stage switches loss terms on instead):

* ``perception``: vehicle / pedestrian segmentation of the past + present frames and the HD map;
* ``prediction``: + the segmentation of the future frames (discounted ``0.95 ** t``);
* ``planning``: + the planning loss of the model's own head (max-margin + SGRU imitation), with
  the gt occupancy and gt map in the cost and ``cam_front`` detached, as the official trainer does.

Every enabled task is combined by Kendall uncertainty weighting (``UncertaintyWeighting``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import torch
from pydantic import BaseModel, ConfigDict, Field

from sad_deploy.errors import ConfigError
from sad_deploy.sad.model import SAD
from sad_deploy.train.losses import (
    cost_volume_loss,
    depth_loss,
    hdmap_loss,
    segmentation_loss,
    trajectory_l1_loss,
)

Batch = Mapping[str, torch.Tensor | list[str]]


@dataclass(frozen=True, slots=True)
class StageLosses:
    """Which loss terms a stage switches on."""

    future: bool
    planning: bool

    @property
    def tasks(self) -> tuple[str, ...]:
        """Uncertainty-weighting task names of the stage, in the official order."""
        base = ("segmentation", "pedestrian", "hdmap")
        return (*base, "planning") if self.planning else base


# One table keyed by stage name; the trainer never branches on the name itself.
STAGE_LOSSES: dict[str, StageLosses] = {
    "perception": StageLosses(future=False, planning=False),
    "prediction": StageLosses(future=True, planning=False),
    "planning": StageLosses(future=True, planning=True),
}


@dataclass(frozen=True, slots=True)
class LossRecipe:
    """The loss-recipe fields of a TrainConfig; the defaults are the official losses."""

    margin_weight: float = 0.5
    imitation_warmup: bool = False
    costvolume_weight: float = 0.0
    costvolume_radius: float = 4.0
    oracle_refine: bool = False
    vehicle_weight: float | None = None  # class-1 CE weight of vehicles (official 2.0)
    depth_supervision: bool = False  # the "depths" task (official GT_DEPTH: False)


class StageConfig(BaseModel):
    """One stage of the schedule: its name (a key of STAGE_LOSSES), epochs and learning rate."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str
    epochs: int = Field(ge=0)
    lr: float = Field(gt=0)

    def losses(self) -> StageLosses:
        """The loss switches of this stage."""
        if self.name not in STAGE_LOSSES:
            raise ConfigError(
                f"unknown training stage {self.name!r}; use one of {sorted(STAGE_LOSSES)}"
            )
        return STAGE_LOSSES[self.name]


class TrainConfig(BaseModel):
    """Everything that fixes a training run (stored with every checkpoint for resumption)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    model: str = "tiny"
    n_train: int = Field(600, gt=0)
    train_seed: int = 0
    seed: int = 0
    batch_size: int = Field(1, gt=0)
    weight_decay: float = Field(1e-7, ge=0)
    grad_clip: float = Field(5.0, gt=0)
    final_lr_fraction: float = Field(0.1, gt=0, le=1)
    threads: int = Field(2, gt=0)
    log_every: int = Field(25, gt=0)
    cache_dir: str | None = None
    # Deviations from the official recipe, all off by default (the official values):
    margin_weight: float = Field(0.5, ge=0)  # weight of the max-margin term (official 0.5)
    imitation_warmup: bool = False  # SGRU imitation term in the non-planning stages too
    planning_lr_scale: float = Field(1.0, gt=0)  # lr multiplier of the planning head
    clip_uncertainty: bool = True  # clip the uncertainty scalars' gradients with the network's
    vehicle_density: float | None = Field(None, ge=0)  # training scenes only; None: scene default
    init_from: str | None = None  # start from these weights instead of init_weights
    # After init_from: zero the planning decoder's last Linear. Weights trained without the
    # residual refinement output absolute positions, which a residual head would add twice.
    zero_residual: bool = False
    costvolume_weight: float = Field(0.0, ge=0)  # dense cost-volume target term (official: none)
    costvolume_radius: float = Field(4.0, gt=0)  # metres from the gt point where the target is 1
    oracle_refine: bool = False  # SGRU imitation refines the candidate nearest the gt
    vehicle_weight: float | None = Field(None, gt=0)  # vehicle class weight; None: official 2
    spike_margin_weight: float = Field(0.0, ge=0)  # train.margins regulariser (official: none)
    spike_margin_width: float = Field(0.1, gt=0)  # distance from threshold where it stops
    # Cross-entropy of the lift's depth logits against the renderer's depth (the official
    # LIFT.GT_DEPTH option, off in SAD; its lidar target is exact depth here).
    depth_supervision: bool = False

    stages: tuple[StageConfig, ...] = (
        StageConfig(name="perception", epochs=2, lr=1e-3),
        StageConfig(name="prediction", epochs=1, lr=5e-4),
        StageConfig(name="planning", epochs=1, lr=2e-4),
    )

    def loss_recipe(self) -> LossRecipe:
        """The loss-recipe part of the config."""
        return LossRecipe(
            self.margin_weight,
            self.imitation_warmup,
            self.costvolume_weight,
            self.costvolume_radius,
            self.oracle_refine,
            self.vehicle_weight,
            self.depth_supervision,
        )

    def check(self) -> TrainConfig:
        """Validate the stage names; returns self."""
        for stage in self.stages:
            stage.losses()
        return self


# Official class weights: vehicle [1, 2], pedestrian [1, 10]; top-k 0.25, future discount 0.95.
VEHICLE_WEIGHTS = (1.0, 2.0)
PEDESTRIAN_WEIGHTS = (1.0, 10.0)
TOP_K = 0.25
FUTURE_DISCOUNT = 0.95


def _tensor(batch: Batch, key: str) -> torch.Tensor:
    value = batch[key]
    if not isinstance(value, torch.Tensor):
        raise ConfigError(f"batch field {key!r} must be a tensor, got {type(value).__name__}")
    return value


def gt_occupancy(batch: Batch, n_present: int) -> torch.Tensor:
    """(B, F, X, Y) bool: gt vehicles OR pedestrians in the future frames."""
    seg = _tensor(batch, "segmentation")[:, n_present:, 0]
    ped = _tensor(batch, "pedestrian")[:, n_present:, 0]
    return (seg == 1) | (ped == 1)


def forward_batch(model: SAD, batch: Batch) -> dict[str, torch.Tensor | None]:
    """The model's perception + prediction forward on a collated batch."""
    return model(
        _tensor(batch, "image"),
        _tensor(batch, "intrinsics"),
        _tensor(batch, "extrinsics"),
        _tensor(batch, "future_egomotion"),
    )


def _seg_pair(
    output: Mapping[str, torch.Tensor | None], batch: Batch, key: str, frames: int
) -> tuple[torch.Tensor, torch.Tensor]:
    logits = output[key]
    if logits is None:
        raise ConfigError(f"the model gave no {key!r} output; enable that head in the config")
    return logits[:, :frames], _tensor(batch, key)[:, :frames]


OFFICIAL_MARGIN_WEIGHT = 0.5


def oracle_candidates(model: SAD, batch: Batch) -> torch.Tensor:
    """(B, T, 3): per sample, the commanded candidate with the least mean L2 to the gt."""
    trajs = _tensor(batch, "sample_trajectory")[:, :, 1:]
    gt = _tensor(batch, "gt_trajectory")[:, 1:]
    head = model.planning
    rows = []
    for b, command in enumerate(batch["command"]):
        start, count = 0, trajs.shape[1]
        if command in head.commands:  # the block the planner would score (its official fallback)
            start, count = head.commands.index(command) * head.num, head.num
        block = trajs[b, start : start + count]
        error = (block[..., :2] - gt[b, None, :, :2]).norm(dim=-1).mean(dim=-1)
        rows.append(block[int(error.argmin())])
    return torch.stack(rows)


def past_egomotion(model: SAD, batch: Batch) -> torch.Tensor:
    """(B, S, 6): the model input ``future_egomotion`` of the past frames, as forward reads it."""
    return _tensor(batch, "future_egomotion")[:, : model.receptive_field]


def gt_cost_cells(model: SAD, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, T, 2) (row, col) cells where the cost function reads the gt points, and cell sizes."""
    term = model.planning.cost_function.costvolume
    gt = _tensor(batch, "gt_trajectory")[:, 1:, :2]
    mirrored = gt * torch.tensor([-1.0, 1.0], device=gt.device)  # as CostFunction does
    rows, cols = term.discretize(mirrored[:, None])
    return torch.stack([rows[:, 0], cols[:, 0]], dim=-1), term.dx


def _head_plan(
    model: SAD, output: Mapping[str, torch.Tensor | None], batch: Batch
) -> tuple[torch.Tensor, torch.Tensor]:
    """The head's own training call (gt occupancy and map, cam_front detached): (L, final)."""
    n_present = model.receptive_field
    cam_front, cost_volume = output["cam_front"], output["costvolume"]
    if cam_front is None or cost_volume is None:
        raise ConfigError("planning needs the cam_front and costvolume outputs of the model")
    loss, final_traj = model.planning(
        cam_front.detach(),
        _tensor(batch, "sample_trajectory")[:, :, 1:],
        _tensor(batch, "gt_trajectory")[:, 1:],
        cost_volume[:, n_present:],
        gt_occupancy(batch, n_present),
        _tensor(batch, "hdmap").float(),
        list(batch["command"]),
        _tensor(batch, "target_point"),
        egomotion=past_egomotion(model, batch),
    )
    if not isinstance(loss, torch.Tensor):
        raise ConfigError("planning returned no loss; call it with the model in train mode")
    return loss, final_traj


def _oracle_imitation(
    model: SAD, output: Mapping[str, torch.Tensor | None], batch: Batch
) -> torch.Tensor:
    cam_front = output["cam_front"]
    if cam_front is None:
        raise ConfigError("planning needs the cam_front output of the model")
    head = model.planning
    h0 = head.initial_state(cam_front.detach())
    refined = head.refine(oracle_candidates(model, batch), h0, _tensor(batch, "target_point"))
    return trajectory_l1_loss(refined, _tensor(batch, "gt_trajectory")[:, 1:])


def planning_task_loss(
    model: SAD,
    output: Mapping[str, torch.Tensor | None],
    batch: Batch,
    margin_weight: float = OFFICIAL_MARGIN_WEIGHT,
    recipe: LossRecipe | None = None,
) -> torch.Tensor:
    """Planning loss with gt occupancy and gt map in the cost, cam_front detached (official).

    The head returns ``L = 0.5 * M + I`` (M max-margin, I SGRU imitation); another margin
    weight w gives ``I + w * M = I + 2 w (L - I)``, with I recomputed from the refined trajectory.
    ``recipe`` may swap I for the imitation of the refined oracle candidate (``oracle_refine``)
    and add ``costvolume_weight * cost_volume_loss`` (deviations; see ``TrainConfig``).
    """
    recipe = recipe if recipe is not None else LossRecipe(margin_weight)
    gt = _tensor(batch, "gt_trajectory")[:, 1:]
    if recipe.oracle_refine:
        loss = _oracle_imitation(model, output, batch)
        if margin_weight > 0.0:
            head_loss, final_traj = _head_plan(model, output, batch)
            own = trajectory_l1_loss(final_traj, gt)
            loss = loss + (margin_weight / OFFICIAL_MARGIN_WEIGHT) * (head_loss - own)
    else:
        head_loss, final_traj = _head_plan(model, output, batch)
        loss = head_loss
        if margin_weight != OFFICIAL_MARGIN_WEIGHT:
            loss = trajectory_l1_loss(final_traj, gt)
            if margin_weight > 0.0:  # at 0 no margin graph: it would only add zero gradients
                loss = loss + (margin_weight / OFFICIAL_MARGIN_WEIGHT) * (head_loss - loss)
    if recipe.costvolume_weight > 0.0:
        cost_volume = output["costvolume"]
        if cost_volume is None:
            raise ConfigError("the cost-volume target needs the model's costvolume output")
        cells, cell_size = gt_cost_cells(model, batch)
        future = cost_volume[:, model.receptive_field :]
        term = cost_volume_loss(future, cells, cell_size, recipe.costvolume_radius)
        loss = loss + recipe.costvolume_weight * term
    return loss


def _depth_task(output: Mapping[str, torch.Tensor | None], batch: Batch) -> torch.Tensor:
    logits = output["depth_prediction"]
    if logits is None:
        raise ConfigError("depth supervision needs the model's depth_prediction output")
    if "depth" not in batch:
        raise ConfigError(
            "depth supervision needs a 'depth' field in the batch: render the scenes with "
            "SceneConfig.depth_bound set (the trainer does when depth_supervision is on)"
        )
    return depth_loss(logits, _tensor(batch, "depth"))


def task_losses(
    model: SAD,
    batch: Batch,
    stage: StageLosses,
    margin_weight: float = OFFICIAL_MARGIN_WEIGHT,
    imitation_warmup: bool = False,
    recipe: LossRecipe | None = None,
) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor | None]]:
    """Unweighted task losses of one batch for ``stage``, and the model outputs.

    ``imitation_warmup`` adds the planning task with margin weight 0 (SGRU imitation only) to
    stages without planning; it trains only the planning head, as cam_front is detached (and,
    with a cost-volume term in ``recipe``, the network below the cost volume). ``recipe``, when
    given, overrides ``margin_weight`` and ``imitation_warmup``.
    """
    if recipe is not None:
        margin_weight, imitation_warmup = recipe.margin_weight, recipe.imitation_warmup
    else:
        recipe = LossRecipe(margin_weight, imitation_warmup)
    n_present = model.receptive_field
    vehicle = VEHICLE_WEIGHTS if recipe.vehicle_weight is None else (1.0, recipe.vehicle_weight)
    output = forward_batch(model, batch)
    frames = n_present + model.n_future if stage.future else n_present
    losses = {
        key: segmentation_loss(
            *_seg_pair(output, batch, key, frames),
            weights,
            n_present=n_present,
            future_discount=FUTURE_DISCOUNT,
            top_k_ratio=TOP_K,
        )
        for key, weights in (("segmentation", vehicle), ("pedestrian", PEDESTRIAN_WEIGHTS))
    }
    hd_logits = output["hdmap"]
    if hd_logits is None:
        raise ConfigError("the model gave no 'hdmap' output; enable the HD-map head")
    losses["hdmap"] = hdmap_loss(hd_logits, _tensor(batch, "hdmap"))
    if recipe.depth_supervision:
        losses["depths"] = _depth_task(output, batch)
    if stage.planning:
        losses["planning"] = planning_task_loss(model, output, batch, margin_weight, recipe)
    elif imitation_warmup:
        losses["planning"] = planning_task_loss(model, output, batch, 0.0, recipe)
    return losses, output
