"""Training losses of SAD: segmentation, HD map, planning, and Kendall uncertainty weighting.

They follow the official code (``sad/losses.py`` = ST-P3 ``stp3/losses.py``, ``sad/trainer.py``,
``sad/models/planning_model.py``) term by term, written as functions of explicit tensors so the
planner and the training loop can call them without a config object.

Conventions shared with the official code:

* segmentation logits are a sequence ``(B, S, C, H, W)`` whose first ``n_present`` frames are the
  past and present (discount 1) and whose frame ``n_present - 1 + t`` (t >= 1) is weighted by
  ``future_discount ** t``;
* pixels labelled ``ignore_index`` get zero loss but still count in the mean (and in the top-k
  pool), as ``F.cross_entropy(reduction="none")`` gives them;
* top-k keeps, per frame (per sample for the HD map), the ``int(ratio * H * W)`` largest
  per-pixel losses after discounting.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from sad_deploy.errors import ConfigError, DataError

IGNORE_INDEX = 255


def top_k_mean(loss: torch.Tensor, ratio: float | None) -> torch.Tensor:
    """Mean of the ``int(ratio * P)`` largest entries of each row of ``loss`` (N, P).

    With ``ratio=None`` this is the plain mean over everything.
    """
    if ratio is None:
        return loss.mean()
    if not 0.0 < ratio <= 1.0:
        raise ConfigError(
            f"top-k ratio {ratio} is outside (0, 1]; use e.g. 0.25, or None to disable"
        )
    k = int(ratio * loss.shape[-1])
    if k == 0:
        raise ConfigError(
            f"top-k ratio {ratio} keeps no pixel of a map with {loss.shape[-1]} pixels; "
            "raise the ratio or use a larger map"
        )
    return torch.topk(loss, k, dim=-1, largest=True, sorted=False).values.mean()


def sequence_discounts(
    seq_len: int, n_present: int, future_discount: float, *, like: torch.Tensor
) -> torch.Tensor:
    """Per-frame weights (S,): 1 for the first ``n_present`` frames, then ``d, d ** 2, ...``."""
    if not 0 < n_present <= seq_len:
        raise DataError(
            f"sequence of {seq_len} frames cannot hold n_present={n_present} past+present frames; "
            "pass the model's receptive field and the full (past + future) sequence"
        )
    exponents = torch.arange(seq_len, device=like.device, dtype=like.dtype) - (n_present - 1)
    return torch.pow(torch.as_tensor(future_discount, dtype=like.dtype), exponents.clamp(min=0))


def segmentation_loss(
    logits: torch.Tensor,
    target: torch.Tensor,
    class_weights: Sequence[float] | torch.Tensor,
    *,
    n_present: int = 3,
    future_discount: float = 0.95,
    top_k_ratio: float | None = 0.25,
    ignore_index: int = IGNORE_INDEX,
) -> torch.Tensor:
    """Discounted, class-weighted, top-k cross-entropy over a BEV sequence.

    ``logits`` (B, S, C, H, W); ``target`` (B, S, 1, H, W) or (B, S, H, W) class indices.
    Per pixel ``l = w[y] * -log softmax(z)[y]`` (0 where ``y == ignore_index``), times the frame
    discount; then the mean of the top-k per (sample, frame), averaged over all frames.
    """
    if logits.dim() != 5:
        raise DataError(
            f"segmentation logits must be (B, S, C, H, W), got shape {tuple(logits.shape)}"
        )
    b, s, c, h, w = logits.shape
    if target.dim() == 5:
        if target.shape[2] != 1:
            raise DataError(
                "segmentation target must be an index map with one channel, got "
                f"{tuple(target.shape)}"
            )
        target = target[:, :, 0]
    if tuple(target.shape) != (b, s, h, w):
        raise DataError(
            f"segmentation target {tuple(target.shape)} does not match logits {tuple(logits.shape)}"
        )
    weight = torch.as_tensor(class_weights, dtype=logits.dtype, device=logits.device)
    if weight.numel() != c:
        raise ConfigError(f"{weight.numel()} class weights given for {c} segmentation classes")
    pixel = F.cross_entropy(
        logits.reshape(b * s, c, h, w),
        target.reshape(b * s, h, w).long(),
        weight=weight,
        ignore_index=ignore_index,
        reduction="none",
    ).view(b, s, h * w)
    pixel = pixel * sequence_discounts(s, n_present, future_discount, like=pixel).view(1, s, 1)
    return top_k_mean(pixel, top_k_ratio)


@dataclass(frozen=True, slots=True)
class HDMapElement:
    """One binary HD-map layer: its two-logit slice, CE class weights, top-k and loss weight."""

    name: str
    class_weights: tuple[float, float]
    top_k_ratio: float | None
    train_weight: float = 1.0


# The Planning config: lane_divider [1, 5] with top-k 0.25, drivable_area [1, 1] without.
SAD_HDMAP_ELEMENTS: tuple[HDMapElement, ...] = (
    HDMapElement("lane_divider", (1.0, 5.0), 0.25),
    HDMapElement("drivable_area", (1.0, 1.0), None),
)


def hdmap_loss(
    logits: torch.Tensor,
    target: torch.Tensor,
    elements: Sequence[HDMapElement] = SAD_HDMAP_ELEMENTS,
    *,
    ignore_index: int = IGNORE_INDEX,
) -> torch.Tensor:
    """Sum over elements i of ``train_weight_i * topk_mean(CE(logits[:, 2i:2i+2], target[:, i]))``.

    ``logits`` (B, 2E, H, W); ``target`` (B, E, H, W) with values in {0, 1} (or ``ignore_index``).
    Top-k is taken per sample over the H*W pixels.
    """
    n = len(elements)
    if logits.dim() != 4 or target.dim() != 4 or logits.shape[1] != 2 * n or target.shape[1] != n:
        raise DataError(
            f"HD-map logits {tuple(logits.shape)} / target {tuple(target.shape)} do not fit "
            f"{n} elements: expected (B, {2 * n}, H, W) and (B, {n}, H, W)"
        )
    total = logits.new_zeros(())
    for i, element in enumerate(elements):
        weight = torch.as_tensor(element.class_weights, dtype=logits.dtype, device=logits.device)
        pixel = F.cross_entropy(
            logits[:, 2 * i : 2 * i + 2],
            target[:, i].long(),
            weight=weight,
            ignore_index=ignore_index,
            reduction="none",
        )
        total = total + top_k_mean(pixel.flatten(1), element.top_k_ratio) * element.train_weight
    return total


def max_margin_loss(
    cost_fo: torch.Tensor,
    cost_fc: torch.Tensor,
    gt_cost_fo: torch.Tensor,
    gt_cost_fc: torch.Tensor,
    trajs: torch.Tensor,
    gt_traj: torch.Tensor,
) -> torch.Tensor:
    """ST-P3's max-margin planning term, averaged over the batch.

    L_b = max_n relu( sum_t relu(gt_fo_t - fo_nt) + (gt_fc - fc_n)
                      + mean_t ||tau_nt - tau*_t||^2 )

    Shapes: ``cost_fo`` (B, N, T), ``cost_fc`` (B, N), ``gt_cost_fo`` (B, 1, T) or (B, T),
    ``gt_cost_fc`` (B, 1) or (B,), ``trajs`` (B, N, T, >=2), ``gt_traj`` (B, T, >=2) or
    (B, 1, T, >=2). Only x, y of the trajectories enter the squared distance.
    """
    b, n, t = cost_fo.shape
    gt_fo = gt_cost_fo.reshape(b, 1, t)
    gt_fc = gt_cost_fc.reshape(b, 1)
    gt_xy = gt_traj.reshape(b, 1, t, -1)[..., :2]
    if tuple(cost_fc.shape) != (b, n) or tuple(trajs.shape[:3]) != (b, n, t):
        raise DataError(
            f"max-margin inputs disagree: cost_fo {tuple(cost_fo.shape)}, cost_fc "
            f"{tuple(cost_fc.shape)}, trajs {tuple(trajs.shape)}; "
            "expected (B, N, T), (B, N), (B, N, T, 2+)"
        )
    sq_dist = ((trajs[..., :2] - gt_xy) ** 2).sum(dim=-1).mean(dim=-1)
    margin = F.relu(gt_fo - cost_fo).sum(dim=-1) + (gt_fc - cost_fc) + sq_dist
    return F.relu(margin).max(dim=-1).values.mean()


def trajectory_l1_loss(
    pred_traj: torch.Tensor,
    gt_traj: torch.Tensor,
    axis_weights: Sequence[float] = (10.0, 1.0),
) -> torch.Tensor:
    """Mean over (B, T, 2) of ``w_axis * smooth_l1(pred - gt)`` (beta 1) on the x, y columns."""
    if pred_traj.shape[:-1] != gt_traj.shape[:-1]:
        raise DataError(
            f"refined trajectory {tuple(pred_traj.shape)} and ground truth {tuple(gt_traj.shape)} "
            "must share (B, T)"
        )
    weight = torch.as_tensor(axis_weights, dtype=pred_traj.dtype, device=pred_traj.device)
    loss = F.smooth_l1_loss(
        pred_traj[..., :2], gt_traj[..., :2].to(pred_traj.dtype), reduction="none"
    )
    return (loss * weight).mean()


def planning_loss(
    margin: torch.Tensor,
    pred_traj: torch.Tensor,
    gt_traj: torch.Tensor,
    *,
    margin_weight: float = 0.5,
    axis_weights: Sequence[float] = (10.0, 1.0),
) -> torch.Tensor:
    """SAD's planning loss: ``margin_weight * margin + trajectory_l1_loss(pred, gt)``."""
    return margin * margin_weight + trajectory_l1_loss(pred_traj, gt_traj, axis_weights)


def uncertainty_weighted(loss: torch.Tensor, log_weight: torch.Tensor) -> torch.Tensor:
    """Kendall weighting of one task: ``loss / (2 e^w) + w / 2``; d/dw = -loss / (2 e^w) + 1/2."""
    return loss / (2.0 * torch.exp(log_weight)) + 0.5 * log_weight


def depth_loss(
    logits: torch.Tensor, target: torch.Tensor, ignore_index: int = IGNORE_INDEX
) -> torch.Tensor:
    """Cross-entropy of depth logits (B, S, N, D, h, w) against bins (B, S, N, h, w).

    The mean is over the labelled columns only (``ignore_index`` marks the rest: sky, and
    surfaces beyond the bins); with none labelled the loss is 0 and passes no gradient.
    """
    if logits.dim() != 6 or target.shape != logits.shape[:3] + logits.shape[4:]:
        raise DataError(
            f"depth logits {tuple(logits.shape)} and targets {tuple(target.shape)} must be "
            "(B, S, N, D, h, w) and (B, S, N, h, w)"
        )
    flat = logits.flatten(0, 2)
    labels = target.flatten(0, 2).to(torch.long)
    if not bool((labels != ignore_index).any()):
        return flat.sum() * 0.0
    return F.cross_entropy(flat, labels, ignore_index=ignore_index)


# Task names of the uncertainty weighting, in the official trainer's order ("depths": the
# official GT_DEPTH option's depth supervision).
SAD_TASKS: tuple[str, ...] = ("segmentation", "pedestrian", "hdmap", "planning", "depths")


class UncertaintyWeighting(nn.Module):
    """Learnable log-variance scalars ``<task>_weight`` (init 0), named as the official trainer's.

    ``terms(losses)`` returns the official loss dictionary: ``<task>`` = loss / (2 e^w) and
    ``<task>_uncertainty`` = w / 2; ``forward`` returns their sum.
    """

    def __init__(self, tasks: Sequence[str] = SAD_TASKS) -> None:
        super().__init__()
        if len(set(tasks)) != len(tasks) or not tasks:
            raise ConfigError(
                f"uncertainty weighting needs distinct, non-empty task names, got {tasks}"
            )
        self.tasks = tuple(tasks)
        for task in self.tasks:
            self.register_parameter(f"{task}_weight", nn.Parameter(torch.tensor(0.0)))

    def log_weight(self, task: str) -> torch.Tensor:
        """The learnable scalar w of ``task``."""
        if task not in self.tasks:
            raise ConfigError(f"no uncertainty weight for task {task!r}; known tasks: {self.tasks}")
        param: torch.Tensor = getattr(self, f"{task}_weight")
        return param

    def terms(self, losses: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Weighted loss and uncertainty term of every task present in ``losses``."""
        out: dict[str, torch.Tensor] = {}
        for task, loss in losses.items():
            w = self.log_weight(task)
            out[task] = loss / (2.0 * torch.exp(w))
            out[f"{task}_uncertainty"] = 0.5 * w
        return out

    def forward(self, losses: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Total loss: sum over tasks of ``loss / (2 e^w) + w / 2``."""
        if not losses:
            raise DataError("uncertainty weighting got no task losses to combine")
        return torch.stack(list(self.terms(losses).values())).sum()


def cost_volume_target(
    cells: torch.Tensor, shape: tuple[int, int], cell_size: torch.Tensor, radius: float
) -> torch.Tensor:
    """(B, T, H, W) target cost: ``min(1, d / radius)`` for the distance d (m) to each gt cell.

    ``cells`` (B, T, 2) are the (row, col) cells of the gt points, as the cost function looks
    them up; ``cell_size`` (2,) the metres per row and per column. The cost function reads the
    volume clamped to [0, 1] (x 100), so 0 on the expert's path and 1 far from it spans its range.
    """
    if radius <= 0:
        raise ConfigError(f"cost-volume target radius must be positive, got {radius}")
    h, w = shape
    rows = torch.arange(h, device=cells.device, dtype=torch.float32).view(1, 1, h, 1)
    cols = torch.arange(w, device=cells.device, dtype=torch.float32).view(1, 1, 1, w)
    dr = (rows - cells[..., 0, None, None].float()) * float(cell_size[0])
    dc = (cols - cells[..., 1, None, None].float()) * float(cell_size[1])
    return torch.clamp(torch.sqrt(dr**2 + dc**2) / radius, max=1.0)


def cost_volume_loss(
    cost_volume: torch.Tensor, cells: torch.Tensor, cell_size: torch.Tensor, radius: float
) -> torch.Tensor:
    """Dense smooth-L1 of the raw cost volume (B, T, H, W) against ``cost_volume_target``.

    A deviation from the official recipe (off by default): the max-margin term reaches the
    volume only through its [0, 1] clamp and only at the most violating candidate, so a volume
    that starts negative never learns where the expert drives. This term gives every cell a
    gradient towards "cheap on the expert's path at t, expensive elsewhere". Cells near the
    path (a few % of the map) are weighted up to 10x, or a flat 1 everywhere would be a cheap
    minimum.
    """
    if cost_volume.dim() != 4 or tuple(cells.shape) != (*cost_volume.shape[:2], 2):
        raise DataError(
            f"cost volume {tuple(cost_volume.shape)} needs gt cells (B, T, 2), got "
            f"{tuple(cells.shape)}; pass the future frames of the volume and the gt trajectory"
        )
    shape = (int(cost_volume.shape[2]), int(cost_volume.shape[3]))
    target = cost_volume_target(cells, shape, cell_size, radius)
    target = target.to(cost_volume.dtype)
    weight = 1.0 + 9.0 * (1.0 - target)
    return (F.smooth_l1_loss(cost_volume, target, beta=0.1, reduction="none") * weight).mean()
