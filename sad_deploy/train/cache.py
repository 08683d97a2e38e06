"""Synthetic training data generated once: a scene config matching a model, and a sample cache.

Generation runs at ~25 samples/s/core, a training step at ~1 s, so the set is rendered up front
(to a cache folder of ``save_scene`` files, or into memory) and every epoch reads it back.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import torch
from rich.progress import Progress

from sad_deploy.data.synthetic import (
    SceneConfig,
    SyntheticDataset,
    load_scene,
    save_scene,
)
from sad_deploy.errors import DataError
from sad_deploy.sad.config import SADConfig

Sample = dict[str, torch.Tensor | str]


def bev_bound(values: tuple[float, ...] | list[float]) -> tuple[float, float, float]:
    """A (lower, upper, step) bound as a typed triple."""
    lower, upper, step = values
    return (float(lower), float(upper), float(step))


def scene_config_for(cfg: SADConfig) -> SceneConfig:
    """The synthetic scene config whose images, intrinsics, frames and BEV grid fit ``cfg``."""
    return SceneConfig.for_model(cfg)


class CachedDataset(torch.utils.data.Dataset[Sample]):
    """``SyntheticDataset(config, n, seed)`` rendered once, read back from disk or memory."""

    def __init__(
        self,
        config: SceneConfig,
        n_samples: int,
        seed: int,
        cache_dir: str | Path | None = None,
        progress: bool = True,
    ) -> None:
        self.source = SyntheticDataset(config, n_samples, seed)
        # The folder name carries a digest of the config: a changed config never reads stale files.
        digest = hashlib.sha256(repr(config).encode()).hexdigest()[:10]
        self.folder = None if cache_dir is None else Path(cache_dir) / f"{digest}_seed{seed}"
        self._memory: list[Sample] = []
        self._fill(progress)

    def _path(self, index: int) -> Path:
        if self.folder is None:
            raise DataError("this dataset keeps its samples in memory and has no cache folder")
        return self.folder / f"{index:06d}.safetensors"

    def _fill(self, progress: bool) -> None:
        n = len(self.source)
        if self.folder is not None:
            self.folder.mkdir(parents=True, exist_ok=True)
        with Progress(disable=not progress, transient=True) as bar:
            task = bar.add_task(f"rendering {n} synthetic samples", total=n)
            for i in range(n):
                if self.folder is None:
                    self._memory.append(self.source[i])
                elif not self._path(i).is_file():
                    tmp = self._path(i).with_suffix(".tmp")
                    save_scene(self.source[i], tmp)
                    tmp.replace(self._path(i))  # atomic: a killed run leaves no half file
                bar.advance(task)

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, index: int) -> Sample:
        if self.folder is None:
            return self._memory[index]
        return load_scene(self._path(index))
