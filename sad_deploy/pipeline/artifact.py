"""The compiled artifact directory: written atomically, read back by `run`, `report`, `inspect`.

Layout::

    artifact.json          manifest: schema, how it was compiled (profile, model, scene)
    config.yaml            the model config
    graph/graph.json       the IR (ir.save) ...
    graph/params.safetensors   ... and its parameters
    quantized/             the quantized graph the executor ran (quant.save_quantized)
    placement.json         Placement.save
    outputs.safetensors    the run's graph outputs (BEV maps, trajectories)
    report.json            CompileReport (deterministic bytes)
    report.schema.json     its JSON Schema
    report.md, report.html the rendered report (figures embedded in the HTML)
    timings.json           wall time per stage (the only non-deterministic file)

The directory is built as a sibling temp directory and renamed into place, so an interrupted
compile leaves the previous artifact (or nothing), never a half-written one.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from pydantic import ValidationError
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from sad_deploy import ir
from sad_deploy.errors import ArtifactError
from sad_deploy.partition import Placement
from sad_deploy.quantize import QuantizedGraph, load_quantized
from sad_deploy.report.model import CompileReport, schema_json

ARTIFACT_SCHEMA = "sad_deploy.artifact/1"
MANIFEST = "artifact.json"
GRAPH_DIR = "graph"
QUANTIZED_DIR = "quantized"
PLACEMENT = "placement.json"
OUTPUTS = "outputs.safetensors"
REPORT_JSON = "report.json"
REPORT_SCHEMA = "report.schema.json"
REPORT_MD = "report.md"
REPORT_HTML = "report.html"
TIMINGS = "timings.json"
CONFIG = "config.yaml"


def dump_json(data: object) -> str:
    return json.dumps(data, sort_keys=True, indent=2) + "\n"


def write_outputs(outputs: Mapping[str, torch.Tensor], path: Path) -> None:
    """Graph outputs as safetensors (contiguous CPU copies)."""
    save_file({k: v.detach().cpu().contiguous() for k, v in outputs.items()}, str(path))


def read_outputs(path: Path) -> dict[str, torch.Tensor]:
    """Outputs written by `write_outputs`; ArtifactError if unreadable."""
    try:
        return load_file(str(path))
    except (SafetensorError, OSError) as exc:
        raise ArtifactError(f"cannot read {path}: {exc}; re-run `sad-deploy compile`") from exc


def _check_target(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise ArtifactError(f"--out {out} is a file; give a directory path")
    if out.is_dir() and any(out.iterdir()) and not (out / MANIFEST).is_file():
        raise ArtifactError(
            f"--out {out} exists and is not a sad-deploy artifact; choose another directory "
            "or remove it"
        )


def write_atomically(out: Path, fill: Callable[[Path], None]) -> Path:
    """Let ``fill`` write a fresh directory, then move it to ``out`` (replacing an artifact)."""
    out = out.resolve()
    _check_target(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        fill(tmp)
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
            old.rmdir()
            out.rename(old)
            tmp.rename(out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


@dataclass(frozen=True, slots=True)
class Artifact:
    """A compiled artifact directory, read lazily."""

    path: Path
    manifest: Mapping[str, Any]

    @property
    def report(self) -> CompileReport:
        """The parsed report.json."""
        p = self.path / REPORT_JSON
        try:
            return CompileReport.from_json(p.read_text())
        except (OSError, ValidationError) as exc:
            raise ArtifactError(
                f"{p} is missing or not a valid report ({exc.__class__.__name__}); re-run "
                "`sad-deploy compile`"
            ) from exc

    def graph(self) -> ir.Graph:
        """The compiled IR graph."""
        return ir.load(self.path / GRAPH_DIR)

    def quantized(self) -> QuantizedGraph:
        """The quantized graph the compile executed."""
        return load_quantized(self.path / QUANTIZED_DIR)

    def placement(self) -> Placement:
        """The placement."""
        return Placement.load(self.path / PLACEMENT)

    def outputs(self) -> dict[str, torch.Tensor]:
        """The compile run's graph outputs."""
        return read_outputs(self.path / OUTPUTS)


def is_artifact(path: str | Path) -> bool:
    """Whether ``path`` is an artifact directory (has a manifest)."""
    return (Path(path) / MANIFEST).is_file()


def open_artifact(path: str | Path) -> Artifact:
    """Open an artifact directory; ArtifactError says what is wrong and what to run."""
    p = Path(path)
    if not p.is_dir():
        raise ArtifactError(f"artifact {p} does not exist; run `sad-deploy compile --out {p}`")
    try:
        manifest = json.loads((p / MANIFEST).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ArtifactError(
            f"{p} is not a sad-deploy artifact (no readable {MANIFEST}); run "
            f"`sad-deploy compile --out {p}`"
        ) from exc
    if manifest.get("schema") != ARTIFACT_SCHEMA:
        raise ArtifactError(
            f"{p}/{MANIFEST} has schema {manifest.get('schema')!r}, this version reads "
            f"{ARTIFACT_SCHEMA!r}; re-run `sad-deploy compile`"
        )
    return Artifact(p, manifest)


def manifest_of(options: Mapping[str, object]) -> dict[str, object]:
    """The manifest: schema plus how the artifact was compiled (strings or None)."""
    return {
        "schema": ARTIFACT_SCHEMA,
        **{k: None if v is None else str(v) for k, v in options.items()},
    }


__all__ = [
    "ARTIFACT_SCHEMA",
    "Artifact",
    "dump_json",
    "is_artifact",
    "manifest_of",
    "open_artifact",
    "read_outputs",
    "schema_json",
    "write_atomically",
    "write_outputs",
]
