"""Train the default tiny SAD model on synthetic scenes (the committed training command).

    .venv/bin/python scripts/train_tiny.py --out runs/tiny --cache-dir runs/cache --threads 1

It runs the three-stage schedule (``DEFAULT_STAGES`` and the recipe below), then evaluates the
weights on a held-out synthetic set (another seed, default scene density) and prints the metrics
as JSON. ``--resume`` continues from the last epoch checkpoint in ``--out``. ``--official`` drops
the recipe's deviations (margin weight 0.5, no imitation warm-up, one lr, clip everything,
default vehicle density, vehicle class weight 2, no cost-volume target, no oracle refinement).
``--margin-weight``, ``--costvolume-weight``, ``--costvolume-radius`` and
``--oracle-refine / --no-oracle-refine`` override those recipe fields; with ``--init-from W
--stages planning:1:LR`` they run a planning fine-tune of W. ``--zero-residual`` zeroes the
planning decoder's last Linear after ``--init-from`` (for weights trained without the config's
residual refinement, whose decoder outputs absolute positions). ``--depth-supervision`` adds
the depth cross-entropy of the official ``GT_DEPTH`` option (off in the recipe, as in SAD).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

# Imported up front: a module edited while a long run trains must not break its final step.
from sad_deploy.train.evaluate import evaluate_weights
from sad_deploy.train.schedule import StageConfig, TrainConfig
from sad_deploy.train.trainer import train

DEFAULT_STAGES = (
    StageConfig(name="perception", epochs=2, lr=1e-3),
    StageConfig(name="prediction", epochs=1, lr=1e-3),
    StageConfig(name="planning", epochs=1, lr=5e-4),
)

# The recipe's deviations from the official loss set-up, and why (see models/tiny/MODEL_CARD.md).
RECIPE = {
    "margin_weight": 0.01,  # the max-margin term is ~500 m^2 on the synthetic scenes
    "imitation_warmup": True,  # the SGRU trains in every stage (cam_front is detached)
    "planning_lr_scale": 20.0,  # its decoder must output positions of up to ~40 m
    "clip_uncertainty": False,  # d/dw of a ~500 loss would take the whole clip budget
    "vehicle_density": 5.0,  # 2.5x the default: ~2 % vehicle cells instead of ~0.8 %
    "vehicle_weight": 10.0,  # official 2: vehicles stayed below p = 0.5 everywhere
    "costvolume_weight": 1.0,  # dense target for the cost volume (the margin never reaches it)
    "oracle_refine": True,  # the SGRU learns to refine the candidate nearest the gt
}
# Not in the recipe: ``--depth-supervision`` (the official GT_DEPTH option) changed the
# held-out vehicle IoU by < 0.001 in a 1000-step run (models/tiny/MODEL_CARD.md).
# Not in the recipe: ``--spike-margin-weight 30`` (train.margins) cut the float model's spike
# flips under 1e-6 weight noise 10x, but not those of BN folding or 8-bit weights, and cost
# drivable / lane IoU (models/tiny/MODEL_CARD.md, "Robustness experiment").


def parse_stages(text: str) -> tuple[StageConfig, ...]:
    """``"perception:1:1e-3,planning:1:5e-4"`` -> the stage configs (name:epochs:lr)."""
    stages = []
    for item in text.split(","):
        name, epochs, lr = item.split(":")
        stages.append(StageConfig(name=name, epochs=int(epochs), lr=float(lr)))
    return tuple(stages)


# Recipe fields that the command line may override (the fine-tune experiments use them).
OVERRIDABLE = (
    "margin_weight",
    "costvolume_weight",
    "costvolume_radius",
    "spike_margin_weight",
    "spike_margin_width",
    "vehicle_weight",
    "vehicle_density",
)
# Recipe switches with --key / --no-key flags.
SWITCHES = ("oracle_refine", "depth_supervision")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line of the training command."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/tiny"))
    parser.add_argument("--cache-dir", type=str, default=None)
    parser.add_argument("--n-train", type=int, default=250)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n-val", type=int, default=60)
    parser.add_argument("--val-seed", type=int, default=1)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--log-every", type=int, default=10)
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--official", action="store_true", help="the official loss set-up")
    parser.add_argument("--stages", type=parse_stages, default=DEFAULT_STAGES)
    parser.add_argument("--init-from", type=str, default=None, help="start from these weights")
    for key in OVERRIDABLE:
        parser.add_argument(f"--{key.replace('_', '-')}", type=float, default=None)
    for key in SWITCHES:
        flag = f"--{key.replace('_', '-')}"
        parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=None)
    parser.add_argument("--zero-residual", action="store_true", help="after --init-from")
    return parser.parse_args(argv)


def build_config(args: argparse.Namespace) -> TrainConfig:
    """The TrainConfig of the parsed command line: recipe (or official), then overrides."""
    overrides = {key: getattr(args, key) for key in OVERRIDABLE if getattr(args, key) is not None}
    overrides |= {key: getattr(args, key) for key in SWITCHES if getattr(args, key) is not None}
    return TrainConfig(
        model="tiny",
        n_train=args.n_train,
        train_seed=args.seed,
        seed=args.seed,
        cache_dir=args.cache_dir,
        threads=args.threads,
        log_every=args.log_every,
        stages=args.stages,
        init_from=args.init_from,
        zero_residual=args.zero_residual,
        **(({} if args.official else RECIPE) | overrides),
    )


def main() -> None:
    """Parse the arguments, train, evaluate on the held-out set, print the metrics."""
    args = parse_args()
    torch.set_num_threads(args.threads)
    config = build_config(args)
    start = time.perf_counter()
    weights = train(config, args.out, resume=args.resume)
    print(f"training wall time: {time.perf_counter() - start:.0f} s")
    metrics = evaluate_weights(weights, "tiny", args.n_val, args.val_seed, args.cache_dir)
    print(json.dumps(metrics, indent=1, sort_keys=True))


if __name__ == "__main__":
    main()
