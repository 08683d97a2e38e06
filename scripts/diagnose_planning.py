"""Where the tiny model's plan error comes from, on the held-out synthetic set.

    .venv/bin/python scripts/diagnose_planning.py --weights models/tiny/weights.safetensors \
        --n-samples 60 --seed 1 --cache-dir runs/cache

Per sample it measures (mean L2 over the 6 future points, metres):

* ``oracle``: the commanded candidate nearest the gt (the best any selection could do);
* ``select_gt_inputs``: the cost function's argmin with the gt occupancy and gt map (the
  training-time inputs) and the model's cost volume; ``select_pred``: the same with the model's
  own occupancy and map (evaluation); ``final``: the SGRU-refined plan (evaluation);
* ``cost_volume_in_range``: the fraction of future cost-volume cells inside (0, 1), the only
  range in which the clamped volume term of the cost changes (and passes a gradient).

It prints the means as JSON.
"""

from __future__ import annotations

import argparse
import json

import torch

from sad_deploy.data.synthetic import collate
from sad_deploy.sad import build_model, load_checkpoint
from sad_deploy.sad.model import SAD
from sad_deploy.train.cache import CachedDataset, scene_config_for
from sad_deploy.train.schedule import Batch, forward_batch, gt_occupancy, oracle_candidates


def _mean_l2(traj: torch.Tensor, gt: torch.Tensor) -> float:
    return float((traj[..., :2] - gt[..., :2]).norm(dim=-1).mean())


def diagnose_sample(model: SAD, batch: Batch) -> dict[str, float]:
    """The measures of one collated sample (see the module docstring)."""
    p = model.receptive_field
    trajs, gt = batch["sample_trajectory"], batch["gt_trajectory"]
    target, hd_gt = batch["target_point"], batch["hdmap"]
    assert isinstance(trajs, torch.Tensor) and isinstance(gt, torch.Tensor)
    assert isinstance(target, torch.Tensor) and isinstance(hd_gt, torch.Tensor)
    with torch.no_grad():
        out = forward_batch(model, batch)
        seg, ped, hd = out["segmentation"], out["pedestrian"], out["hdmap"]
        cam, volume = out["cam_front"], out["costvolume"]
        assert seg is not None and ped is not None and hd is not None
        assert cam is not None and volume is not None
        occupancy = (seg[:, p:].argmax(dim=2) == 1) | (ped[:, p:].argmax(dim=2) == 1)
        commands = list(batch["command"])
        args = (cam, trajs[:, :, 1:], volume[:, p:])
        pred = model.planning.plan(*args, occupancy, hd, commands, target)
        with_gt = model.planning.plan(
            *args, gt_occupancy(batch, p), hd_gt.float(), commands, target
        )
    future = volume[:, p:]
    return {
        "oracle": _mean_l2(oracle_candidates(model, batch), gt[:, 1:]),
        "select_gt_inputs": _mean_l2(with_gt.selected_traj, gt[:, 1:]),
        "select_pred": _mean_l2(pred.selected_traj, gt[:, 1:]),
        "final": _mean_l2(pred.final_traj, gt[:, 1:]),
        "cost_volume_in_range": float(((future > 0) & (future < 1)).float().mean()),
    }


def main() -> None:
    """Parse the arguments, run every sample, print the means."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", default="models/tiny/weights.safetensors")
    parser.add_argument("--n-samples", type=int, default=60)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--cache-dir", default=None)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)
    model = build_model("tiny")
    load_checkpoint(model, args.weights)
    model.eval()
    data = CachedDataset(scene_config_for(model.cfg), args.n_samples, args.seed, args.cache_dir)
    sums: dict[str, float] = {}
    for i in range(len(data)):
        for key, value in diagnose_sample(model, collate([data[i]])).items():
            sums[key] = sums.get(key, 0.0) + value
    print(json.dumps({k: v / len(data) for k, v in sums.items()}, indent=1))


if __name__ == "__main__":
    main()
