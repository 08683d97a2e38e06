"""``export_onnx``: an IR graph as a standard-op ONNX model that onnxruntime executes.

Every op is lowered through the table ``ONNX_EXPORTERS`` (op type -> exporter). Stateful ops
(LIF, LIFMembrane, TemporalFusion) are unrolled over their static time/frame length, so the
model uses standard ONNX ops only. Tensors carry the time axis first: an IR value with
per-step shape S and T steps is the ONNX tensor (T, *S).

Every op type of the IR has an entry (the host ops too: BEVSplat's voxel pooling in
``onnx_splat``, the ST-P3 TrajectoryCost in ``onnx_cost``, the opt-in EgoMotionPrior in
``onnx_prior``), so the tiny SAD graph exports whole. A node that ONNX cannot express (no
entry, or an exporter that raises ``ExportError``: BatchNorm on float64, Sub or Div of bools,
BEVSplat over several z cells) cuts the graph: the cut node's value becomes a model input
named after the node, and the values it reads become model outputs named after those values,
so a host computes the cut op between two runs (or feeds recorded values). The report lists
each cut with its reason.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import onnx
from onnx import helper

from sad_deploy.errors import ExportError
from sad_deploy.export import onnx_cost, onnx_layout, onnx_nn, onnx_prior, onnx_splat
from sad_deploy.export.onnx_emit import ExportFn, OnnxEmitter, held_shape, value_info
from sad_deploy.export.report import CutNode, ExportReport
from sad_deploy.ir.graph import Graph, Node
from sad_deploy.ir.ops_base import Op
from sad_deploy.ir.ops_host import BEVSplat, EgoMotionPrior, TrajectoryCost
from sad_deploy.ir.tensor import TensorMeta
from sad_deploy.ir.verify import verify

#: Op type -> ONNX exporter; a type missing here is cut out of the exported model.
ONNX_EXPORTERS: Mapping[type[Op], ExportFn] = {
    **onnx_nn.EXPORTERS,
    **onnx_layout.EXPORTERS,
    BEVSplat: onnx_splat.bev_splat,
    TrajectoryCost: onnx_cost.trajectory_cost,
    EgoMotionPrior: onnx_prior.ego_motion_prior,
}

#: Opsets the exporter emits (ReduceMean/Split/Squeeze take axes as inputs from 18 on).
MIN_OPSET = 18
DEFAULT_OPSET = 18


class _Lowering:
    """State of one export: the emitter, IR value -> ONNX name, and the cut bookkeeping."""

    def __init__(self, graph: Graph) -> None:
        self.graph = graph
        self.em = OnnxEmitter(graph)
        self.env: dict[str, str] = {i.name: i.name for i in graph.inputs}
        self.boundary_in: dict[str, TensorMeta] = {}
        self.boundary_out: dict[str, TensorMeta] = {}
        self.cut: list[CutNode] = []

    def lower(self, node: Node) -> None:
        fn = ONNX_EXPORTERS.get(type(node.op))
        if fn is None:
            self._cut(node, f"{node.op.type_name} has no standard-ONNX lowering")
            return
        mark = self.em.begin(node)
        ins = tuple(self.env[v] for v in node.inputs)
        metas = tuple(self.graph.meta(v) for v in node.inputs)
        try:
            self.env[node.name] = fn(self.em, node, ins, metas)
        except ExportError as exc:
            self.em.rollback(mark)
            self._cut(node, str(exc))

    def _cut(self, node: Node, reason: str) -> None:
        self.cut.append(CutNode.of(node, reason))
        self.env[node.name] = node.name
        self.boundary_in[node.name] = node.meta
        for value in node.inputs:
            if not self.graph.is_input(value) and value not in self.boundary_in:
                self.boundary_out[value] = self.graph.meta(value)

    def model(self, opset: int) -> tuple[onnx.ModelProto, ExportReport]:
        em, graph = self.em, self.graph
        outputs = [value_info(key, graph.meta(v)) for key, v in graph.outputs.items()]
        for key, value in graph.outputs.items():
            em.nodes.append(
                helper.make_node("Identity", [self.env[value]], [key], name=f"{key}#out")
            )
        for value, meta in self.boundary_out.items():
            outputs.append(value_info(value, meta))
            if self.env[value] != value:
                em.nodes.append(
                    helper.make_node("Identity", [self.env[value]], [value], name=f"{value}#out")
                )
        used = {i for n in em.nodes for i in n.input}
        inputs = [value_info(i.name, i.meta) for i in graph.inputs if i.name in used]
        inputs += [value_info(n, m) for n, m in self.boundary_in.items() if n in used]
        names = [v.name for v in inputs + outputs]
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ExportError(
                f"ONNX input/output names {dup} collide (an output key equals a cut value's "
                "name); rename the graph output key"
            )
        body = helper.make_graph(
            em.nodes, "sad_deploy", inputs, outputs, list(em.initializers.values())
        )
        model = helper.make_model(
            body, opset_imports=[helper.make_opsetid("", opset)], producer_name="sad_deploy"
        )
        report = ExportReport(
            path=None,
            opset=opset,
            onnx_nodes=len(em.nodes),
            inputs={v.name: _dims(v) for v in inputs},
            outputs={v.name: _dims(v) for v in outputs},
            boundary_inputs=[n for n in self.boundary_in if n in used],
            boundary_outputs=list(self.boundary_out),
            dropped_inputs=[i.name for i in graph.inputs if i.name not in used],
            cut=self.cut,
        )
        return model, report


def _dims(info: onnx.ValueInfoProto) -> list[int]:
    return [d.dim_value for d in info.type.tensor_type.shape.dim]


def to_onnx(graph: Graph, *, opset: int = DEFAULT_OPSET) -> tuple[onnx.ModelProto, ExportReport]:
    """Lower ``graph`` to a checked ONNX model; cut nodes are listed in the report."""
    if not MIN_OPSET <= opset <= onnx.defs.onnx_opset_version():
        raise ExportError(
            f"opset {opset} is not supported; pick one in {MIN_OPSET}.."
            f"{onnx.defs.onnx_opset_version()} (the exporter passes axes as inputs)"
        )
    verify(graph)
    lowering = _Lowering(graph)
    for node in graph.nodes:
        lowering.lower(node)
    model, report = lowering.model(opset)
    try:
        onnx.checker.check_model(model, full_check=True)
    except onnx.checker.ValidationError as exc:
        raise ExportError(f"the exported ONNX model fails onnx.checker: {exc}") from None
    return model, report


def export_onnx(graph: Graph, path: str | Path, *, opset: int = DEFAULT_OPSET) -> ExportReport:
    """Write ``graph`` as an ONNX model to ``path``; returns the report (cuts, I/O shapes)."""
    model, report = to_onnx(graph, opset=opset)
    onnx.save(model, str(path))
    return report.model_copy(update={"path": str(path)})


__all__ = ["DEFAULT_OPSET", "ONNX_EXPORTERS", "export_onnx", "held_shape", "to_onnx"]
