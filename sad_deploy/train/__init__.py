"""Training and evaluation of SAD: losses, three-stage schedule, metrics, trainer, evaluation.

The names below load on first use, so ``python -m sad_deploy.train.evaluate`` runs a module
that this package has not imported already (runpy warns about that case).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sad_deploy.train.evaluate import evaluate, evaluate_weights
    from sad_deploy.train.schedule import STAGE_LOSSES, StageConfig, TrainConfig
    from sad_deploy.train.trainer import init_weights, train

_HOMES = {
    "STAGE_LOSSES": "schedule",
    "StageConfig": "schedule",
    "TrainConfig": "schedule",
    "evaluate": "evaluate",
    "evaluate_weights": "evaluate",
    "init_weights": "trainer",
    "train": "trainer",
}

__all__ = [
    "STAGE_LOSSES",
    "StageConfig",
    "TrainConfig",
    "evaluate",
    "evaluate_weights",
    "init_weights",
    "train",
]


def __getattr__(name: str) -> Any:
    if name not in _HOMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_HOMES[name]}"), name)
