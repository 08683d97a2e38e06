"""Vehicle IoU that perfect present-frame perception would reach, on synthetic scenes.

    .venv/bin/python scripts/vehicle_iou_ceiling.py --n-samples 60 --seed 1

The evaluation's ``iou_vehicle`` pools the present frame and the 6 future frames. This script
scores two oracles on the same frames and scenes (the held-out set by default): ``static``
holds every vehicle's exact present box still, ``cv`` moves it on at the exact velocity of its
last past step (constant velocity, the pose difference between the last two past frames). Both
read the scene's true poses, so they bound what a model with perfect present-frame perception
and that simple a motion model would score. It prints the IoUs as JSON; no model is run.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from sad_deploy.data.labels import object_labels, rasterise_boxes, to_present_frame
from sad_deploy.data.scene import VEHICLE, Scene, SceneConfig, generate_scene
from sad_deploy.sad.config import SADConfig
from sad_deploy.train.cache import scene_config_for
from sad_deploy.train.metrics import IntersectionOverUnion

ORACLES = ("static", "cv")


def oracle_masks(config: SceneConfig, scene: Scene, n_present: int) -> dict[str, np.ndarray]:
    """Per oracle, the predicted vehicle masks (F + 1, X, Y) of the present and future frames."""
    grid, n_frames = config.bev_grid(), config.sequence_length
    agents = scene.agents
    vehicles = np.flatnonzero(agents.kind == VEHICLE)
    local = to_present_frame(scene, agents.poses[:n_frames])[:, vehicles]
    present, step = local[n_present - 1], local[n_present - 1] - local[n_present - 2]
    sizes = agents.size[vehicles]
    out = {}
    for name, velocity in (("static", 0.0 * step), ("cv", step)):
        frames = [
            rasterise_boxes(grid, sizes, present + k * velocity).any(axis=0)
            if len(vehicles)
            else np.zeros((grid.nx, grid.ny), dtype=bool)
            for k in range(n_frames - n_present + 1)
        ]
        out[name] = np.stack(frames)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", default="tiny", help="model config the scenes derive from")
    parser.add_argument("--n-samples", type=int, default=60)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    cfg = SADConfig.load(args.model)
    scenes = scene_config_for(cfg)
    p = cfg.time_receptive_field
    metrics = {name: IntersectionOverUnion(2) for name in ORACLES}
    present = {name: IntersectionOverUnion(2) for name in ORACLES}
    for i in range(args.n_samples):
        # the same generator draw as SyntheticDataset: the scene is drawn first from [seed, i]
        scene = generate_scene(scenes, np.random.default_rng([args.seed, i]))
        target = torch.from_numpy(object_labels(scene, scenes.bev_grid(), scenes.sequence_length)[
            "segmentation"][p - 1 :, 0])  # fmt: skip
        for name, masks in oracle_masks(scenes, scene, p).items():
            pred = torch.from_numpy(masks.astype(np.int64))
            metrics[name].update(pred[None, :, None], target[None, :, None])
            present[name].update(pred[None, :1, None], target[None, :1, None])
    result = {f"iou_vehicle_{n}": float(m.compute()[1]) for n, m in metrics.items()}
    result.update({f"iou_vehicle_present_{n}": float(m.compute()[1]) for n, m in present.items()})
    print(json.dumps(result, indent=1, sort_keys=True))


if __name__ == "__main__":
    main()
