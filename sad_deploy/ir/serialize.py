"""``save``/``load``: a graph as ``graph.json`` (versioned schema) plus ``params.safetensors``.

Ops are written generically from their dataclass fields, ``{"type": "Conv2d", "weight": ...,
"stride": [2, 2], ...}``; tuples become JSON lists and come back as tuples. The round trip is
exact: ops compare equal, params are bitwise equal and keep their container (numpy or torch),
and ``format_graph`` gives the same text.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.numpy import load_file, save_file

from sad_deploy.errors import GraphError
from sad_deploy.ir.graph import Graph, GraphInput, Node
from sad_deploy.ir.ops import OP_TYPES
from sad_deploy.ir.ops_base import Op
from sad_deploy.ir.tensor import Array, TensorMeta, array_dtype, array_shape, to_numpy
from sad_deploy.ir.verify import verify

SCHEMA = "sad_deploy.ir.graph/1"
GRAPH_FILE = "graph.json"
PARAMS_FILE = "params.safetensors"


def _encode(value: object, where: str) -> Any:
    if isinstance(value, tuple):
        return [_encode(v, where) for v in value]
    if value is None or isinstance(value, bool | int | float | str):
        return value
    raise GraphError(f"{where}: field value {value!r} is not plain data; use tuples and scalars")


def _decode(value: Any) -> Any:
    return tuple(_decode(v) for v in value) if isinstance(value, list) else value


def op_to_dict(op: Op) -> dict[str, Any]:
    """The JSON form of an op: its type name and every dataclass field."""
    out: dict[str, Any] = {"type": op.type_name}
    for f in dataclasses.fields(op):  # type: ignore[arg-type]
        out[f.name] = _encode(getattr(op, f.name), f"{op.type_name}.{f.name}")
    return out


def op_from_dict(data: dict[str, Any], where: str = "") -> Op:
    """Rebuild an op from ``op_to_dict`` output; GraphError for unknown types or fields."""
    prefix = f"{where}: " if where else ""
    type_name = data.get("type")
    cls = OP_TYPES.get(str(type_name))
    if cls is None:
        raise GraphError(
            f"{prefix}unknown op type {type_name!r}; the file needs a newer sad_deploy "
            f"(known: {', '.join(sorted(OP_TYPES))})"
        )
    fields = {k: _decode(v) for k, v in data.items() if k != "type"}
    try:
        return cls(**fields)
    except TypeError as exc:
        raise GraphError(f"{prefix}{type_name} fields {sorted(fields)} do not fit: {exc}") from None


def _meta_to_dict(meta: TensorMeta) -> dict[str, Any]:
    return {"shape": list(meta.shape), "dtype": meta.dtype, "kind": meta.kind, "steps": meta.steps}


def _meta_from_dict(data: dict[str, Any]) -> TensorMeta:
    return TensorMeta(tuple(data["shape"]), data["dtype"], data["kind"], int(data["steps"]))


def _node_to_dict(node: Node) -> dict[str, Any]:
    out = {
        "name": node.name,
        "op": op_to_dict(node.op),
        "inputs": list(node.inputs),
        "meta": _meta_to_dict(node.meta),
        "source": node.source,
    }
    if node.group:  # only grouped graphs carry the key, so older files read unchanged
        out["group"] = node.group
    return out


def graph_to_dict(graph: Graph) -> dict[str, Any]:
    """The ``graph.json`` document (parameter values excluded)."""
    return {
        "schema": SCHEMA,
        "inputs": [{"name": i.name, "meta": _meta_to_dict(i.meta)} for i in graph.inputs],
        "nodes": [_node_to_dict(n) for n in graph.nodes],
        "outputs": dict(graph.outputs),
        "params": {
            name: {
                "shape": list(array_shape(value)),
                "dtype": array_dtype(value),
                "container": "torch" if isinstance(value, torch.Tensor) else "numpy",
            }
            for name, value in sorted(graph.params.items())
        },
    }


def save(graph: Graph, directory: str | Path) -> Path:
    """Verify and write ``graph`` to ``directory`` (created if needed); returns the directory."""
    verify(graph)
    path = Path(directory)
    path.mkdir(parents=True, exist_ok=True)
    doc = graph_to_dict(graph)
    (path / GRAPH_FILE).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    # np.require keeps 0-d arrays 0-d (ascontiguousarray would make them 1-d).
    arrays = {k: np.require(to_numpy(v), requirements="C") for k, v in graph.params.items()}
    save_file(arrays, str(path / PARAMS_FILE), metadata={"schema": SCHEMA})
    return path


def _load_params(path: Path, declared: dict[str, Any]) -> dict[str, Array]:
    arrays = load_file(str(path / PARAMS_FILE)) if declared else {}
    if set(arrays) != set(declared):
        raise GraphError(
            f"{path / PARAMS_FILE}: holds {sorted(set(arrays) ^ set(declared))} unlike "
            f"{GRAPH_FILE}; save the graph again"
        )
    params: dict[str, Array] = {}
    for name, info in declared.items():
        value: Array = arrays[name]
        if info["container"] == "torch":
            value = torch.from_numpy(arrays[name].copy())
        if list(array_shape(value)) != info["shape"] or array_dtype(value) != info["dtype"]:
            raise GraphError(f"{path}: parameter {name!r} does not match its declaration")
        params[name] = value
    return params


def _graph_from_dict(doc: dict[str, Any], path: Path) -> Graph:
    where = path / GRAPH_FILE
    nodes = tuple(
        Node(
            n["name"],
            op_from_dict(n["op"], f"{where}: node %{n['name']}"),
            tuple(n["inputs"]),
            _meta_from_dict(n["meta"]),
            n["source"],
            n.get("group", ""),
        )
        for n in doc["nodes"]
    )
    inputs = tuple(GraphInput(i["name"], _meta_from_dict(i["meta"])) for i in doc["inputs"])
    return Graph(nodes, inputs, doc["outputs"], _load_params(path, doc["params"]))


def load(directory: str | Path) -> Graph:
    """Read a graph written by ``save`` and verify it; any defect raises ``GraphError``."""
    path = Path(directory)
    try:
        doc = json.loads((path / GRAPH_FILE).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise GraphError(f"{path / GRAPH_FILE}: cannot read the graph ({exc})") from None
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        found = doc.get("schema") if isinstance(doc, dict) else None
        raise GraphError(
            f"{path / GRAPH_FILE}: schema {found!r} is not {SCHEMA!r}; "
            "re-export the graph with this version of sad_deploy"
        )
    try:
        graph = _graph_from_dict(doc, path)
    except (KeyError, TypeError, ValueError, OSError, SafetensorError) as exc:
        raise GraphError(
            f"{path}: malformed graph files ({type(exc).__name__}: {exc}); save the graph again"
        ) from None
    verify(graph)
    return graph
