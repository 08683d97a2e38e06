"""Save and load a `QuantizedGraph`: its graph through `ir.save`, its spec table as JSON.

The spec table is frozen dataclasses of plain values, so one codec table covers it: each
dataclass becomes an object tagged with its class name, tuples are tagged so they come back as
tuples, and floats are written by `json` with the shortest repr that reads back bit for bit
(the integer run depends on exact scales).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any, Final

from sad_deploy import ir
from sad_deploy.errors import ArtifactError
from sad_deploy.quant.numerics import FloatNumerics, IntNumerics
from sad_deploy.quant.qspec import (
    Conversion,
    GlueSpec,
    GroupSpec,
    NeuronSpec,
    QuantizedGraph,
    SynapseSpec,
)
from sad_deploy.quant.weights import ErrorStats

SCHEMA: Final = "sad_deploy.quantized/1"
SPEC_FILE: Final = "quantization.json"
GRAPH_DIR: Final = "graph"

_TYPES: Final[Mapping[str, type]] = {
    cls.__name__: cls
    for cls in (
        Conversion,
        SynapseSpec,
        NeuronSpec,
        GlueSpec,
        GroupSpec,
        ErrorStats,
        IntNumerics,
        FloatNumerics,
    )
}
_TYPE, _TUPLE = "__type__", "__tuple__"


def _encode(x: Any) -> Any:
    if is_dataclass(x) and not isinstance(x, type):
        return {_TYPE: type(x).__name__, **{f.name: _encode(getattr(x, f.name)) for f in fields(x)}}
    if isinstance(x, tuple):
        return {_TUPLE: [_encode(v) for v in x]}
    if isinstance(x, Mapping):
        return {str(k): _encode(v) for k, v in x.items()}
    return x


def _decode(x: Any) -> Any:
    if isinstance(x, list):
        return [_decode(v) for v in x]
    if not isinstance(x, dict):
        return x
    if _TUPLE in x:
        return tuple(_decode(v) for v in x[_TUPLE])
    if _TYPE in x:
        cls = _TYPES.get(x[_TYPE])
        if cls is None:
            raise ArtifactError(
                f"quantization spec: unknown record type {x[_TYPE]!r}; the artifact was written "
                f"by another sad_deploy version (known: {', '.join(sorted(_TYPES))}); recompile"
            )
        return cls(**{k: _decode(v) for k, v in x.items() if k != _TYPE})
    return {k: _decode(v) for k, v in x.items()}


def save_quantized(qgraph: QuantizedGraph, directory: str | Path) -> Path:
    """Write ``qgraph`` under ``directory`` (created): ``graph/`` and ``quantization.json``."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    ir.save(qgraph.graph, out / GRAPH_DIR)
    doc = {
        "schema": SCHEMA,
        "profile": qgraph.profile,
        "numerics": _encode(qgraph.numerics),
        "specs": _encode(qgraph.specs),
        "groups": _encode(qgraph.groups),
        # JSON keys are strings, so the (node, input index) keys go in as rows.
        "conversions": [[n, i, _encode(c)] for (n, i), c in sorted(qgraph.conversions.items())],
        "host_groups": list(qgraph.host_groups),
        "notes": list(qgraph.notes),
    }
    (out / SPEC_FILE).write_text(json.dumps(doc, sort_keys=True, indent=1) + "\n")
    return out


def load_quantized(directory: str | Path) -> QuantizedGraph:
    """Read what `save_quantized` wrote; ArtifactError when it is missing or foreign."""
    src = Path(directory)
    try:
        doc = json.loads((src / SPEC_FILE).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ArtifactError(
            f"{src / SPEC_FILE}: cannot read the quantization spec ({exc}); recompile the artifact"
        ) from exc
    if doc.get("schema") != SCHEMA:
        raise ArtifactError(
            f"{src / SPEC_FILE}: schema {doc.get('schema')!r}, expected {SCHEMA!r}; recompile"
        )
    return QuantizedGraph(
        graph=ir.load(src / GRAPH_DIR),
        numerics=_decode(doc["numerics"]),
        profile=doc["profile"],
        specs=_decode(doc["specs"]),
        groups=_decode(doc["groups"]),
        conversions={(n, int(i)): _decode(c) for n, i, c in doc["conversions"]},
        host_groups=tuple(doc["host_groups"]),
        notes=tuple(doc["notes"]),
    )
