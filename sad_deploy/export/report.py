"""What an export did, as pydantic models (edge objects, written to JSON next to the file)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict

from sad_deploy.ir.graph import Node


class CutNode(BaseModel):
    """A node the target format cannot express: the graph is cut around it."""

    model_config = ConfigDict(frozen=True)

    name: str
    op_type: str
    source: str = ""
    reason: str

    @classmethod
    def of(cls, node: Node, reason: str) -> CutNode:
        """The cut entry of ``node`` with a reason."""
        return cls(name=node.name, op_type=node.op.type_name, source=node.source, reason=reason)


def cut_summary(cut: list[CutNode], names: int = 3) -> str:
    """The cut nodes, one line per op type: count, first names and the first reason."""
    if not cut:
        return "left out: nothing"
    by_type: dict[str, list[CutNode]] = {}
    for c in cut:
        by_type.setdefault(c.op_type, []).append(c)
    lines = [f"left out {len(cut)} IR nodes:"]
    for op_type, nodes in by_type.items():
        shown = ", ".join(c.name for c in nodes[:names])
        more = f", +{len(nodes) - names} more" if len(nodes) > names else ""
        lines.append(f"  {op_type} x{len(nodes)}: {shown}{more} ({nodes[0].reason})")
    return "\n".join(lines)


class ExportReport(BaseModel):
    """Result of ``export_onnx``: where the model went and which nodes were cut out of it.

    Every ONNX tensor carries the time axis first: an IR value with per-step shape S and
    ``steps`` T is the ONNX tensor (T, *S) (T = 1 for untimed values). A cut node's output is
    an extra model input named after the node; the values it reads are extra model outputs
    named after those values (listed in ``boundary_inputs``/``boundary_outputs``).
    """

    model_config = ConfigDict(frozen=True)

    format: Literal["onnx"] = "onnx"
    path: str | None
    opset: int
    onnx_nodes: int
    inputs: dict[str, list[int]]
    outputs: dict[str, list[int]]
    boundary_inputs: list[str]
    boundary_outputs: list[str]
    dropped_inputs: list[str]
    cut: list[CutNode]
    time_layout: str = "(steps, *per_step_shape)"

    def summary(self) -> str:
        """What was written and which IR nodes were left out (a host computes those)."""
        lines = [f"wrote {self.path}: {self.onnx_nodes} ONNX nodes (opset {self.opset})"]
        lines.append(cut_summary(self.cut))
        if self.cut:
            lines.append(
                f"  their values are model inputs {self.boundary_inputs}; the values they read "
                f"are extra outputs ({len(self.boundary_outputs)})"
            )
        return "\n".join(lines)


class ExportedNode(BaseModel):
    """One IR node and the NIR node (or fan-in) it became."""

    model_config = ConfigDict(frozen=True)

    name: str
    op_type: str
    nir_key: str | None
    nir_type: str
    note: str = ""


class ExportLog(BaseModel):
    """Result of ``export_nir``: the mapping, the discretisation assumed and what was cut."""

    model_config = ConfigDict(frozen=True)

    format: Literal["nir"] = "nir"
    path: str | None
    dt: float
    discretisation: str
    reset_mode: str
    firing_rule: str
    batch: int
    steps: int
    exported: list[ExportedNode]
    cut: list[CutNode]
    inputs: list[str]
    outputs: list[str]

    def summary(self) -> str:
        """What was written, the timing and which IR nodes were left out."""
        return "\n".join(
            [
                f"wrote {self.path}: {len(self.exported)} IR nodes exported "
                f"(batch {self.batch}, {self.steps} steps, dt={self.dt})",
                cut_summary(self.cut),
            ]
        )

    def text(self) -> str:
        """A human-readable summary: one line per exported and per cut node."""
        lines = [
            f"NIR export: dt={self.dt}, {self.discretisation}",
            f"reset: {self.reset_mode}; firing: {self.firing_rule}",
        ]
        lines += [
            f"  {e.name} ({e.op_type}) -> {e.nir_type} {e.note}".rstrip() for e in self.exported
        ]
        lines += [f"  CUT {c.name} ({c.op_type}): {c.reason}" for c in self.cut]
        return "\n".join(lines)
