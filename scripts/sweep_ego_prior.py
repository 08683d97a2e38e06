"""Selection error of the planner for a range of ego-motion prior weights, on training scenes.

    .venv/bin/python scripts/sweep_ego_prior.py --weights runs/base_weights.safetensors \
        --n-samples 60 --seed 0 --vehicle-density 5.0 --cache-dir runs/cache

For every sample it runs the model once (evaluation inputs: predicted occupancy and map) and
scores the commanded candidates with the learned cost C_fc + sum_t C_fo plus w times the
``motion_prior`` distance, for each mode (cv, ctrv) and weight w. It prints, per (mode, w), the
mean L2 over the 6 future points between the argmin and the expert (metres), as JSON. The
default is the training set (seed 0, the training density), so the weight is not chosen on the
held-out scenes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import torch

from sad_deploy.data.synthetic import collate
from sad_deploy.denormals import flushed_denormals
from sad_deploy.sad import build_model, load_checkpoint
from sad_deploy.sad.model import SAD
from sad_deploy.sad.motion_prior import PRIOR_MODES, PriorMode, prior_cost
from sad_deploy.train.cache import CachedDataset, scene_config_for
from sad_deploy.train.schedule import Batch, forward_batch, past_egomotion

WEIGHTS = (0.0, 1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0)


def _tensor(batch: Batch, key: str) -> torch.Tensor:
    value = batch[key]
    assert isinstance(value, torch.Tensor)
    return value


@torch.no_grad()
def sample_errors(model: SAD, batch: Batch) -> dict[str, float]:
    """``"mode w"`` -> mean L2 of the selected candidate to the expert, for one sample."""
    p = model.receptive_field
    out = forward_batch(model, batch)
    seg, ped, hd, volume = out["segmentation"], out["pedestrian"], out["hdmap"], out["costvolume"]
    assert seg is not None and ped is not None and hd is not None and volume is not None
    occupancy = (seg[:, p:].argmax(dim=2) == 1) | (ped[:, p:].argmax(dim=2) == 1)
    trajs = _tensor(batch, "sample_trajectory")[:, :, 1:]
    target = _tensor(batch, "target_point")
    fc, fo, (cand,) = model.planning.score(
        trajs, volume[:, p:], occupancy, hd, list(batch["command"]), target
    )
    block = trajs[:, cand.start : cand.start + cand.count, :, :2]
    learned = (fc + fo.sum(dim=-1))[:, : cand.count]  # the first copy of the tiled block
    gt = _tensor(batch, "gt_trajectory")[0, 1:, :2]
    errors = {}
    for name in PRIOR_MODES:
        mode: PriorMode = "cv" if name == "cv" else "ctrv"
        prior = prior_cost(block, past_egomotion(model, batch), 1.0, mode)
        for w in WEIGHTS:
            pick = int((learned + w * prior).argmin())
            errors[f"{name} {w:g}"] = float((block[0, pick] - gt).norm(dim=-1).mean())
    return errors


def main() -> None:
    """Parse the arguments, run every sample, print the mean error per (mode, weight)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", default="models/tiny/weights.safetensors")
    parser.add_argument("--n-samples", type=int, default=60)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--vehicle-density", type=float, default=5.0)
    parser.add_argument("--cache-dir", default=None)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    model = build_model("tiny")
    load_checkpoint(model, args.weights)
    scenes = dataclasses.replace(scene_config_for(model.cfg), vehicle_density=args.vehicle_density)
    data = CachedDataset(scenes, args.n_samples, args.seed, args.cache_dir)
    totals: dict[str, float] = {}
    with flushed_denormals():
        for i in range(len(data)):
            for key, value in sample_errors(model, collate([data[i]])).items():
                totals[key] = totals.get(key, 0.0) + value / len(data)
    print(json.dumps(totals, indent=1))


if __name__ == "__main__":
    main()
