"""Evaluation of a SAD model on a (synthetic) dataset: IoU, planning L2 / collisions, baselines.

Reported keys (all floats):

* ``iou_vehicle``, ``iou_pedestrian``: IoU of class 1 over the present and future frames
  (``n_present - 1 :``, as the official ``evaluate.py``); ``*_present``: present frame only;
* ``iou_drivable``, ``iou_lane``: HD-map IoU of class 1 (present frame);
* ``plan_{L2,obj_col,obj_box_col}_{1,2,3}s``: the model's plan (eval mode: predicted occupancy,
  predicted map and cost volume in the cost), ST-P3 ``PlanningMetric`` against gt occupancy;
* ``cv_*``: the same metric for a constant-velocity extrapolation (straight ahead along the
  present heading at the speed of the last past ego step); ``ctrv_*``: the last past ego step
  repeated (constant speed and yaw rate), a stronger ego-motion-only baseline;
* ``n_samples``.

Run as ``python -m sad_deploy.train.evaluate --weights W [--n-samples N --seed S]``.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping
from pathlib import Path

import torch
from rich.progress import Progress

from sad_deploy.data.synthetic import collate
from sad_deploy.denormals import flushed_denormals
from sad_deploy.errors import DataError
from sad_deploy.sad import build_model, load_checkpoint
from sad_deploy.sad.bev_grid import BevGrid
from sad_deploy.sad.geometry import pose_vec2mat
from sad_deploy.sad.model import SAD
from sad_deploy.train.cache import CachedDataset, Sample, bev_bound, scene_config_for
from sad_deploy.train.metrics import EgoBox, IntersectionOverUnion, PlanningMetric
from sad_deploy.train.schedule import Batch, forward_batch, gt_occupancy

SEG_KEYS = ("segmentation", "pedestrian")
SEG_NAMES = {"segmentation": "vehicle", "pedestrian": "pedestrian"}
HDMAP_NAMES = ("lane", "drivable")


def _last_step(future_egomotion: torch.Tensor, n_present: int) -> torch.Tensor:
    """(B, 4, 4) pose of the present frame in the previous frame (the last past ego step)."""
    if n_present < 2:
        raise DataError("an ego-motion baseline needs at least one past frame")
    return torch.linalg.inv(pose_vec2mat(future_egomotion[:, n_present - 2].double()))


def _to_plan_axes(fwd_left: torch.Tensor) -> torch.Tensor:
    """(B, F, 2) (x forward, y left) -> (B, F, 3) (x lateral right, y forward, 0)."""
    zeros = torch.zeros_like(fwd_left[..., :1])
    return torch.cat([-fwd_left[..., 1:2], fwd_left[..., 0:1], zeros], dim=-1).float()


def constant_velocity_trajectory(
    future_egomotion: torch.Tensor, n_present: int, n_future: int
) -> torch.Tensor:
    """(B, F, 3): straight ahead at the speed of the last past step, point k = k * |t_{p-1->p}|.

    ``future_egomotion[:, p - 2]`` is inverse(pose_p) @ pose_{p-1}; its inverse moves the ego
    from the previous frame to the present one, and its translation length is the last step.
    """
    step = _last_step(future_egomotion, n_present)[:, :2, 3].norm(dim=-1)
    k = torch.arange(1, n_future + 1, dtype=step.dtype, device=step.device)
    fwd = k[None, :] * step[:, None]
    return _to_plan_axes(torch.stack([fwd, torch.zeros_like(fwd)], dim=-1))


def constant_turn_trajectory(
    future_egomotion: torch.Tensor, n_present: int, n_future: int
) -> torch.Tensor:
    """(B, F, 3): the last past ego step repeated (constant speed and yaw rate), pose_k = M^k."""
    step = _last_step(future_egomotion, n_present)
    pose, points = step, []
    for _ in range(n_future):
        points.append(pose[:, :2, 3])
        pose = pose @ step
    return _to_plan_axes(torch.stack(points, dim=1))


def _field(batch: Batch, key: str) -> torch.Tensor:
    value = batch[key]
    if not isinstance(value, torch.Tensor):
        raise DataError(f"evaluation needs the tensor field {key!r} in every sample")
    return value


# Ego-motion-only baselines, by the key prefix they report under.
BASELINES = {"cv": constant_velocity_trajectory, "ctrv": constant_turn_trajectory}


class Evaluator:
    """Accumulates every metric of ``evaluate`` over batches."""

    def __init__(self, model: SAD) -> None:
        cfg = model.cfg
        self.model = model
        self.n_present = model.receptive_field
        self.seg = {key: IntersectionOverUnion(2) for key in SEG_KEYS}
        self.seg_present = {key: IntersectionOverUnion(2) for key in SEG_KEYS}
        self.hdmap = [IntersectionOverUnion(2) for _ in HDMAP_NAMES]
        grid = BevGrid(bev_bound(cfg.lift.x_bound), bev_bound(cfg.lift.y_bound))
        ego = EgoBox(length=cfg.planning.ego_length, width=cfg.planning.ego_width)
        self.plan = PlanningMetric(model.n_future, grid, ego)
        self.baselines = {
            name: (fn, PlanningMetric(model.n_future, grid, ego)) for name, fn in BASELINES.items()
        }
        self.count = 0

    def _segmentation(self, output: Mapping[str, torch.Tensor | None], batch: Batch) -> None:
        p = self.n_present
        for key in SEG_KEYS:
            logits, target = output[key], batch[key]
            if logits is None or not isinstance(target, torch.Tensor):
                raise DataError(f"evaluation needs the {key!r} output and label")
            pred = logits.argmax(dim=2, keepdim=True)
            self.seg[key].update(pred[:, p - 1 :], target[:, p - 1 :])
            self.seg_present[key].update(pred[:, p - 1], target[:, p - 1])
        hd, target = output["hdmap"], batch["hdmap"]
        if hd is None or not isinstance(target, torch.Tensor):
            raise DataError("evaluation needs the 'hdmap' output and label")
        for i, metric in enumerate(self.hdmap):
            metric.update(hd[:, 2 * i : 2 * i + 2].argmax(dim=1), target[:, i])

    def _planning(self, output: Mapping[str, torch.Tensor | None], batch: Batch) -> None:
        p = self.n_present
        seg, ped = output["segmentation"], output["pedestrian"]
        cam, cost, hd = output["cam_front"], output["costvolume"], output["hdmap"]
        if seg is None or ped is None or cam is None or cost is None or hd is None:
            raise DataError("evaluation of planning needs every model output")
        occupancy_pred = (seg[:, p:].argmax(dim=2) == 1) | (ped[:, p:].argmax(dim=2) == 1)
        trajs, gt, target = (
            batch["sample_trajectory"],
            batch["gt_trajectory"],
            batch["target_point"],
        )
        motion = batch["future_egomotion"]
        if not all(isinstance(t, torch.Tensor) for t in (trajs, gt, target, motion)):
            raise DataError("evaluation needs the planning fields of the sample")
        assert isinstance(trajs, torch.Tensor) and isinstance(gt, torch.Tensor)
        assert isinstance(target, torch.Tensor) and isinstance(motion, torch.Tensor)
        _, final = self.model.planning(
            cam, trajs[:, :, 1:], gt[:, 1:], cost[:, p:], occupancy_pred, hd,
            list(batch["command"]), target, egomotion=motion[:, :p],
        )  # fmt: skip
        occupancy = gt_occupancy(batch, p)
        self.plan.update(final, gt[:, 1:], occupancy)
        for fn, metric in self.baselines.values():
            metric.update(fn(motion, p, self.model.n_future), gt[:, 1:], occupancy)

    @torch.no_grad()
    def update(self, batch: Batch) -> None:
        """Run the model on ``batch`` and add its counts."""
        output = forward_batch(self.model, batch)
        self._segmentation(output, batch)
        self._planning(output, batch)
        self.count += len(batch["command"])

    def compute(self) -> dict[str, float]:
        """The flat metric dictionary (see the module docstring)."""
        out: dict[str, float] = {"n_samples": float(self.count)}
        for key in SEG_KEYS:
            out[f"iou_{SEG_NAMES[key]}"] = float(self.seg[key].compute()[1])
            out[f"iou_{SEG_NAMES[key]}_present"] = float(self.seg_present[key].compute()[1])
        for name, iou in zip(HDMAP_NAMES, self.hdmap, strict=True):
            out[f"iou_{name}"] = float(iou.compute()[1])
        out.update(self.plan.compute().horizons())
        for name, (_, metric) in self.baselines.items():
            scores = metric.compute().horizons()
            out.update({k.replace("plan_", f"{name}_", 1): v for k, v in scores.items()})
        return out


@flushed_denormals()
def evaluate(
    model: SAD,
    dataset: torch.utils.data.Dataset[Sample],
    batch_size: int = 1,
    progress: bool = False,
) -> dict[str, float]:
    """Metrics of ``model`` (put in eval mode) over every sample of ``dataset``.

    Flushes denormals while it runs: decaying membranes reach denormal floats, which are
    ~100x slower on CPU and change no spike.
    """
    n = len(dataset)  # type: ignore[arg-type]
    if n == 0:
        raise DataError("evaluate() got an empty dataset; pass at least one sample")
    model.eval()
    evaluator = Evaluator(model)
    with Progress(disable=not progress, transient=True) as bar:
        task = bar.add_task("evaluating", total=n)
        for start in range(0, n, batch_size):
            samples = [dataset[i] for i in range(start, min(start + batch_size, n))]
            evaluator.update(collate(samples))
            bar.advance(task, len(samples))
    return evaluator.compute()


def evaluate_weights(
    weights: str | Path,
    model_name: str = "tiny",
    n_samples: int = 100,
    seed: int = 1,
    cache_dir: str | Path | None = None,
) -> dict[str, float]:
    """Load ``weights`` into ``build_model(model_name)`` and evaluate on a synthetic set."""
    model = build_model(model_name)
    load_checkpoint(model, weights)
    dataset = CachedDataset(scene_config_for(model.cfg), n_samples, seed, cache_dir)
    return evaluate(model, dataset, progress=True)


def main(argv: list[str] | None = None) -> None:
    """CLI: evaluate a weights file on a held-out synthetic set and print the metrics as JSON."""
    parser = argparse.ArgumentParser(description="Evaluate SAD weights on synthetic scenes.")
    parser.add_argument("--weights", type=Path, required=True)
    parser.add_argument("--model", default="tiny")
    parser.add_argument("--n-samples", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--cache-dir", default=None)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    metrics = evaluate_weights(args.weights, args.model, args.n_samples, args.seed, args.cache_dir)
    print(json.dumps(metrics, indent=1, sort_keys=True))


if __name__ == "__main__":
    main()
