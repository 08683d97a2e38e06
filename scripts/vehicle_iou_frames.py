"""Where a model's vehicle IoU goes: per frame, against its own present frame held still.

    .venv/bin/python scripts/vehicle_iou_frames.py --weights models/tiny/weights.safetensors \
        --n-samples 60 --seed 1 --cache-dir runs/cache

For the present frame and each future frame that ``iou_vehicle`` pools, it prints (as JSON) the
model's IoU, the IoU of the model's own present-frame prediction copied unchanged into that
frame (``held``: a forecast that has learned no motion), the mean predicted vehicle probability
over the grid and the mean number of cells predicted and labelled per sample. A forecast below
``held`` has learned less than "nothing moves"; a high mean probability with few predicted
cells is a diffuse forecast that the argmax reads as background.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from sad_deploy.data.synthetic import collate
from sad_deploy.denormals import flushed_denormals
from sad_deploy.sad import build_model, load_checkpoint
from sad_deploy.sad.model import SAD
from sad_deploy.train.cache import CachedDataset, scene_config_for
from sad_deploy.train.schedule import forward_batch

KEYS = ("intersection", "union", "held_intersection", "held_union", "prob", "pred", "gt")


def frame_sums(model: SAD, dataset: CachedDataset) -> dict[str, torch.Tensor]:
    """Per pooled frame (present, then future), the sums over ``dataset`` of every KEYS entry."""
    first = model.receptive_field - 1
    frames = model.n_future + 1
    sums = {key: torch.zeros(frames, dtype=torch.float64) for key in KEYS}
    with flushed_denormals(), torch.no_grad():
        for i in range(len(dataset)):
            batch = collate([dataset[i]])
            logits = forward_batch(model, batch)["segmentation"]
            label = batch["segmentation"]
            assert logits is not None and isinstance(label, torch.Tensor)
            prob = logits[0, first:].softmax(dim=1)[:, 1]
            pred, gt = prob > 0.5, label[0, first:, 0] == 1
            held = pred[:1].expand_as(pred)
            for key, value in (
                ("intersection", pred & gt),
                ("union", pred | gt),
                ("held_intersection", held & gt),
                ("held_union", held | gt),
                ("pred", pred),
                ("gt", gt),
            ):
                sums[key] += value.flatten(1).sum(dim=1)
            sums["prob"] += prob.flatten(1).mean(dim=1)
    return sums


def summary(sums: dict[str, torch.Tensor], n: int) -> dict[str, object]:
    """The printed figures: per-frame lists (present first) and the pooled IoUs."""

    def rounded(values: torch.Tensor) -> list[float]:
        return [round(float(v), 4) for v in values]

    return {
        "iou": rounded(sums["intersection"] / sums["union"]),
        "held_iou": rounded(sums["held_intersection"] / sums["held_union"]),
        "pooled_iou": round(float(sums["intersection"].sum() / sums["union"].sum()), 4),
        "pooled_held_iou": round(
            float(sums["held_intersection"].sum() / sums["held_union"].sum()), 4
        ),
        "mean_probability": rounded(sums["prob"] / n),
        "predicted_cells": rounded(sums["pred"] / n),
        "labelled_cells": rounded(sums["gt"] / n),
        "n_samples": n,
    }


def main(argv: list[str] | None = None) -> None:
    """Parse the arguments, run the model over the set, print the JSON summary."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", type=Path, required=True)
    parser.add_argument("--model", default="tiny")
    parser.add_argument("--n-samples", type=int, default=60)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--cache-dir", default=None)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    model = build_model(args.model)
    load_checkpoint(model, args.weights)
    model.eval()
    dataset = CachedDataset(scene_config_for(model.cfg), args.n_samples, args.seed, args.cache_dir)
    figures = summary(frame_sums(model, dataset), args.n_samples)
    lines = [f"  {json.dumps(key)}: {json.dumps(value)}" for key, value in figures.items()]
    print("{\n" + ",\n".join(lines) + "\n}")


if __name__ == "__main__":
    main()
