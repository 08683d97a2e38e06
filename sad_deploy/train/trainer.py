"""The SAD training loop: three stages, Adam, grad clipping, checkpoints and resumption.

Determinism: the data order of (stage s, epoch e) is ``randperm`` from a generator seeded with
``(seed, s, e)``, and the global torch RNG is re-seeded the same way at every epoch start, so a
run resumed from an epoch checkpoint continues exactly as the uninterrupted run would have.

Checkpoint folder ``out_dir/checkpoints``: ``last.safetensors`` (model), ``last_trainer.pt``
(optimizer + uncertainty weights, tensors and numbers only, read with ``weights_only=True``) and
``state.json`` (config, position in the schedule, history); each epoch also leaves a copy
``<stage>_e<epoch>.safetensors``. The trained weights go to ``out_dir/weights.safetensors``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Iterator
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import torch
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from torch import nn

from sad_deploy.data.synthetic import collate
from sad_deploy.denormals import flushed_denormals
from sad_deploy.errors import CheckpointError, ConfigError
from sad_deploy.sad import build_model, load_checkpoint, save_checkpoint
from sad_deploy.sad.model import SAD
from sad_deploy.sad.planning import Planning
from sad_deploy.train.cache import CachedDataset, bev_bound, scene_config_for
from sad_deploy.train.losses import UncertaintyWeighting
from sad_deploy.train.margins import spike_margins
from sad_deploy.train.schedule import Batch, StageConfig, TrainConfig, task_losses

STATE_FILE = "state.json"
STATE_FORMAT = "sad_deploy.train_state/1"


def init_weights(model: nn.Module) -> None:
    """Kaiming-normal convs (fan_out, ReLU gain), zero biases, unit BN: spikes flow at step 0.

    The official trunc-normal(0.02) init leaves many LIF layers silent on random weights, which
    stalls surrogate-gradient training from scratch.
    """
    for m in model.modules():
        if isinstance(m, nn.Conv2d | nn.Conv3d | nn.Conv1d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.modules.batchnorm._BatchNorm) and m.affine:
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)


def _zero_residual(model: SAD) -> None:
    """Zero the residual planning head's last decoder Linear (``TrainConfig.zero_residual``)."""
    planning = getattr(model, "planning", None)
    if not isinstance(planning, Planning) or not planning.residual:
        raise ConfigError(
            "zero_residual needs a planning head with planning.residual_refine: true in the "
            "model config; drop --zero-residual or enable the residual refinement"
        )
    planning.zero_residual()


def epoch_order(n: int, seed: int, stage: int, epoch: int) -> list[int]:
    """The sample order of one epoch: a permutation fixed by (seed, stage, epoch)."""
    gen = torch.Generator().manual_seed(_epoch_seed(seed, stage, epoch))
    return [int(i) for i in torch.randperm(n, generator=gen)]


def _epoch_seed(seed: int, stage: int, epoch: int) -> int:
    return (seed * 1_000_003 + stage * 10_007 + epoch) % (2**63)


def cosine_lr(stage: StageConfig, step: int, total: int, final_fraction: float) -> float:
    """lr_t = lr * (f + (1 - f) * (1 + cos(pi * t / T)) / 2) within a stage."""
    frac = min(step / max(total, 1), 1.0)
    return stage.lr * (final_fraction + (1 - final_fraction) * 0.5 * (1 + math.cos(math.pi * frac)))


def batches(dataset: CachedDataset, order: list[int], batch_size: int) -> Iterator[Batch]:
    """Collated batches in ``order`` (the last one may be short)."""
    for start in range(0, len(order), batch_size):
        yield collate([dataset[i] for i in order[start : start + batch_size]])


class Run:
    """The mutable state of one training run: model, weighting, optimizer, position, history."""

    def __init__(self, config: TrainConfig, out_dir: Path) -> None:
        self.config = config
        self.out_dir = out_dir
        self.ckpt_dir = out_dir / "checkpoints"
        self.model: SAD = build_model(config.model)
        self.weighting = UncertaintyWeighting()
        self.stage_index = 0
        self.epoch = 0
        self.step = 0
        self.elapsed_s = 0.0
        self.history: list[dict[str, Any]] = []
        self.optimizer: torch.optim.Optimizer | None = None

    def parameters(self) -> list[nn.Parameter]:
        """Trainable parameters: the network and the uncertainty scalars."""
        params = [p for p in self.model.parameters() if p.requires_grad]
        return params + list(self.weighting.parameters())

    def clipped_parameters(self) -> list[nn.Parameter]:
        """The parameters whose gradient norm is clipped (all, or the network only)."""
        if self.config.clip_uncertainty:
            return self.parameters()
        return [p for p in self.model.parameters() if p.requires_grad]

    def new_optimizer(self, stage: StageConfig) -> torch.optim.Optimizer:
        """A fresh Adam per stage, as each official stage is a separate run.

        The planning head is its own group with ``lr_scale = planning_lr_scale``: its decoder
        must reach metre-scale outputs, which Adam's ~lr-per-step updates take long to grow.
        """
        planning = getattr(self.model, "planning", None)
        head = set() if planning is None else {id(p) for p in planning.parameters()}
        params = self.parameters()
        groups = [
            {"params": [p for p in params if id(p) not in head], "lr_scale": 1.0},
            {
                "params": [p for p in params if id(p) in head],
                "lr_scale": self.config.planning_lr_scale,
            },
        ]
        self.optimizer = torch.optim.Adam(
            [g for g in groups if g["params"]], lr=stage.lr, weight_decay=self.config.weight_decay
        )
        return self.optimizer

    def save(self, tag: str) -> None:
        """Write the epoch checkpoint (model, trainer tensors, JSON state)."""
        self.ckpt_dir.mkdir(parents=True, exist_ok=True)
        meta = {"stage_index": str(self.stage_index), "epoch": str(self.epoch)}
        save_checkpoint(self.model, self.ckpt_dir / "last.safetensors", meta)
        save_checkpoint(self.model, self.ckpt_dir / f"{tag}.safetensors", meta)
        trainer = {
            "weighting": self.weighting.state_dict(),
            "optimizer": None if self.optimizer is None else self.optimizer.state_dict(),
        }
        torch.save(trainer, self.ckpt_dir / "last_trainer.pt")
        state = {
            "format": STATE_FORMAT,
            "config": self.config.model_dump(mode="json"),
            "stage_index": self.stage_index,
            "epoch": self.epoch,
            "step": self.step,
            "elapsed_s": self.elapsed_s,
            "history": self.history,
        }
        tmp = self.ckpt_dir / (STATE_FILE + ".tmp")
        tmp.write_text(json.dumps(state, indent=1))
        tmp.replace(self.ckpt_dir / STATE_FILE)

    def load(self) -> None:
        """Restore the last epoch checkpoint of ``out_dir``."""
        path = self.ckpt_dir / STATE_FILE
        if not path.is_file():
            raise CheckpointError(f"cannot resume: {path} does not exist; train without --resume")
        state = json.loads(path.read_text())
        if state.get("format") != STATE_FORMAT:
            raise CheckpointError(f"{path} has format {state.get('format')!r}, not {STATE_FORMAT}")
        if state["config"] != self.config.model_dump(mode="json"):
            raise ConfigError(
                f"cannot resume from {path}: it was written with a different TrainConfig; "
                "use the same config or a fresh out_dir"
            )
        load_checkpoint(self.model, self.ckpt_dir / "last.safetensors")
        trainer = torch.load(self.ckpt_dir / "last_trainer.pt", weights_only=True)
        self.weighting.load_state_dict(trainer["weighting"])
        self.stage_index, self.epoch = int(state["stage_index"]), int(state["epoch"])
        self.step, self.elapsed_s = int(state["step"]), float(state["elapsed_s"])
        self.history = list(state["history"])
        if trainer["optimizer"] is not None and self.stage_index < len(self.config.stages):
            self.new_optimizer(self.config.stages[self.stage_index]).load_state_dict(
                trainer["optimizer"]
            )


def _progress(console: Console) -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[info]}"),
        console=console,
    )


def _train_step(run: Run, batch: Batch, stage: StageConfig, lr: float) -> dict[str, float]:
    optimizer = run.optimizer
    if optimizer is None:
        raise ConfigError("no optimizer: call Run.new_optimizer(stage) before training steps")
    for group in optimizer.param_groups:
        group["lr"] = lr * group.get("lr_scale", 1.0)
    cfg = run.config
    watch = cfg.spike_margin_weight > 0.0  # no observer otherwise: it would cost a pass
    with spike_margins(cfg.spike_margin_width) if watch else nullcontext() as margins:
        losses, _ = task_losses(run.model, batch, stage.losses(), recipe=cfg.loss_recipe())
    total = run.weighting(losses)
    logged = {k: float(v.detach()) for k, v in losses.items()}
    if margins is not None:
        margin = margins.value()
        total = total + cfg.spike_margin_weight * margin
        logged["spike_margin"] = float(margin.detach())
    optimizer.zero_grad(set_to_none=True)
    total.backward()
    grad_norm = nn.utils.clip_grad_norm_(run.clipped_parameters(), cfg.grad_clip)
    optimizer.step()
    return logged | {"total": float(total.detach()), "grad_norm": float(grad_norm)}


def _run_epoch(run: Run, dataset: CachedDataset, progress: Progress, console: Console) -> None:
    cfg, si, stage = run.config, run.stage_index, run.config.stages[run.stage_index]
    torch.manual_seed(_epoch_seed(cfg.seed, si, run.epoch))
    order = epoch_order(len(dataset), cfg.seed, si, run.epoch)
    per_epoch = math.ceil(len(order) / cfg.batch_size)
    task = progress.add_task(f"{stage.name} e{run.epoch}", total=per_epoch, info="")
    sums: dict[str, float] = {}
    run.model.train()
    for i, batch in enumerate(batches(dataset, order, cfg.batch_size)):
        start = time.perf_counter()
        t = run.epoch * per_epoch + i
        lr = cosine_lr(stage, t, stage.epochs * per_epoch, cfg.final_lr_fraction)
        for k, v in _train_step(run, batch, stage, lr).items():
            sums[k] = sums.get(k, 0.0) + v
        run.step += 1
        run.elapsed_s += time.perf_counter() - start
        progress.update(task, advance=1, info=f"loss {sums['total'] / (i + 1):.3f}")
        if (i + 1) % cfg.log_every == 0 or i + 1 == per_epoch:
            line = " ".join(f"{k}={v / (i + 1):.4f}" for k, v in sums.items())
            console.log(f"{stage.name} e{run.epoch} {i + 1}/{per_epoch} lr={lr:.2e} {line}")
    means = {k: v / per_epoch for k, v in sums.items()}
    run.history.append({"stage": stage.name, "epoch": run.epoch, "step": run.step, **means})
    progress.remove_task(task)


def _run_stage(
    run: Run, dataset: CachedDataset, progress: Progress, console: Console, budget: list[int]
) -> None:
    index = run.stage_index
    stage = run.config.stages[index]
    if run.epoch == 0 or run.optimizer is None:
        run.new_optimizer(stage)
    while run.stage_index == index and run.epoch < stage.epochs and budget[0] != 0:
        _run_epoch(run, dataset, progress, console)
        budget[0] -= 1
        run.epoch += 1
        tag = f"{stage.name}_e{run.epoch - 1}"
        if run.epoch == stage.epochs:  # the saved position is then the next stage's start
            run.stage_index, run.epoch, run.optimizer = run.stage_index + 1, 0, None
        run.save(tag)
    if stage.epochs == 0:
        run.stage_index, run.epoch = run.stage_index + 1, 0


@flushed_denormals()  # decaying membranes hit denormals, which are ~100x slower
def train(
    config: TrainConfig,
    out_dir: str | Path,
    resume: bool = False,
    console: Console | None = None,
    max_epochs: int | None = None,
) -> Path:
    """Run (or resume) the three-stage schedule; returns the path of the trained weights.

    ``max_epochs`` stops this call after that many epochs (resume later with ``resume=True``).
    """
    config = config.check()
    console = console if console is not None else Console()
    torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    out = Path(out_dir)
    run = Run(config, out)
    if resume:
        run.load()
        console.log(f"resumed at stage {run.stage_index}, epoch {run.epoch}, step {run.step}")
    elif config.init_from is not None:
        load_checkpoint(run.model, config.init_from)
        console.log(f"initialised from {config.init_from}")
        if config.zero_residual:
            _zero_residual(run.model)
    else:
        init_weights(run.model)
    scenes = scene_config_for(run.model.cfg)
    if config.vehicle_density is not None:
        scenes = dataclasses.replace(scenes, vehicle_density=config.vehicle_density)
    if config.depth_supervision:
        scenes = dataclasses.replace(scenes, depth_bound=bev_bound(run.model.cfg.lift.d_bound))
    dataset = CachedDataset(scenes, config.n_train, config.train_seed, config.cache_dir)
    with _progress(console) as progress:
        budget = [-1 if max_epochs is None else max_epochs]  # -1: no limit
        while run.stage_index < len(config.stages) and budget[0] != 0:
            _run_stage(run, dataset, progress, console, budget)
    weights = out / "weights.safetensors"
    meta = {"train_config": config.model_dump_json(), "steps": str(run.step)}
    meta["train_seconds"] = f"{run.elapsed_s:.0f}"
    save_checkpoint(run.model.eval(), weights, meta)
    console.log(f"trained {run.step} steps in {run.elapsed_s:.0f} s -> {weights}")
    return weights
