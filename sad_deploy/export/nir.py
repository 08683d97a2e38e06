"""``export_nir``: the spiking part of an IR graph as a NIR graph (neuromorphic ecosystem).

Exported (``NIR_EXPORTERS``): Conv2d (all-ones depthwise convs as SumPool2d), Linear on
(batch, features) as Affine/Linear, hard-reset LIF as LIF, Heaviside as Threshold, AvgPool2d,
flattening Reshape as Flatten, Affine without offset as Scale, and same-shape Add as NIR
fan-in (several edges into one node are summed); an Add read by another Add or by several
nodes is a fan-in into a ``Scale(1)`` marked ``sad_deploy.op = Add``, so the sum keeps its
association and is computed once (``import_nir`` turns it back into one Add). The
discretisation, reset mode and firing rule are in ``nir_nodes`` and in the log and node
metadata. Only one (batch, steps) can be exported (NIR has one clock): the one most exportable
LIF nodes share (``spiking_timing``).

Everything else (Mul, Concat, BatchNorm before ``fold_batchnorm``, MaxPool, time ops such as
RepeatT/MeanT, host ops, LIF with v0 or soft reset, ...) is cut out: its output enters the NIR
graph as an ``Input`` node named after it, the values it reads leave through ``Output`` nodes
named ``output:<value>``, and the log lists it with the reason. ``strict=True`` raises
``ExportError`` listing every such node instead.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import nir

from sad_deploy.errors import ExportError
from sad_deploy.export.nir_nodes import (
    DISCRETISATION,
    FIRING_RULE,
    NIR_EXPORTERS,
    RESET_MODE,
    SUM_KEY,
    FanIn,
    NirContext,
    sample_shape,
)
from sad_deploy.export.report import CutNode, ExportedNode, ExportLog
from sad_deploy.ir.graph import Graph, Node
from sad_deploy.ir.ops import LIF
from sad_deploy.ir.tensor import TensorMeta
from sad_deploy.ir.verify import verify


def nir_key(name: str) -> str:
    """A NIR node key for an IR value name ('/' separates HDF5 groups, so it becomes '|')."""
    return name.replace("/", "|")


def spiking_timing(graph: Graph, dt: float = 1.0) -> tuple[int, int] | None:
    """The (batch, steps) most exportable LIF nodes share (first seen wins a tie); None if none.

    A NIR graph has one batch and one clock, so only one timing's nodes can be exported; the
    stateful neurons' timing picks the spiking part (SAD's encoder runs 4 steps on 18 images,
    its decoder 9 frames on 1 sample; its untimed convs and the planner's stateless
    thresholds would otherwise claim the export).
    """
    ctx = NirContext(graph, dt)
    votes: Counter[tuple[int, int]] = Counter()
    for node in graph.nodes:
        if not isinstance(node.op, LIF) or node.meta.ndim < 2:
            continue
        try:
            NIR_EXPORTERS[LIF](ctx, node)
        except ExportError:
            continue
        votes[(node.meta.shape[0], node.meta.steps)] += 1
    return votes.most_common(1)[0][0] if votes else None


class _NirBuilder:
    """Nodes, edges and the map IR value -> the NIR keys whose sum is that value."""

    def __init__(self, graph: Graph, dt: float) -> None:
        self.ctx = NirContext(graph, dt)
        self.graph = graph
        self.nodes: dict[str, nir.NIRNode] = {}
        self.edges: list[tuple[str, str]] = []
        self.sources: dict[str, list[str]] = {}
        self.exported: list[ExportedNode] = []
        self.cut: list[CutNode] = []
        self.computed: set[str] = set()
        # (batch, steps) of the exported part: NIR has one implicit batch and clock.
        self.timing: tuple[int, int] | None = spiking_timing(graph, dt)

    def _input(self, value: str, meta: TensorMeta) -> list[str]:
        """The NIR sources of ``value``, creating an Input node for an outside value."""
        if value not in self.sources:
            key = nir_key(value)
            node = nir.Input(
                input_type={"input": list(sample_shape(meta))},
                metadata={"sad_deploy.name": value, "sad_deploy.kind": meta.kind},
            )
            self.nodes[key] = node
            self.sources[value] = [key]
        return self.sources[value]

    def _check_timing(self, node: Node) -> None:
        metas = [node.meta, *(self.graph.meta(v) for v in node.inputs)]
        for meta in metas:
            if meta.ndim < 2:
                raise ExportError(f"shape {list(meta.shape)} has no batch axis 0 for NIR to drop")
            if self.timing is None:
                self.timing = (meta.shape[0], meta.steps)
            if (meta.shape[0], meta.steps) != self.timing:
                raise ExportError(
                    f"batch/steps {meta.shape[0]}/{meta.steps} differ from the exported part's "
                    f"{self.timing[0]}/{self.timing[1]}"
                )

    def add(self, node: Node) -> None:
        """Export ``node`` (or cut it, recording why)."""
        try:
            result, srcs = self._lower(node)
        except ExportError as exc:
            self.cut.append(CutNode.of(node, str(exc)))
            return
        self.computed.add(node.name)
        name, op_type = node.name, node.op.type_name
        if isinstance(result, FanIn):
            self.sources[name] = srcs
            note = f"sum of {srcs} by fan-in"
            self.exported.append(
                ExportedNode(name=name, op_type=op_type, nir_key=None, nir_type="fan-in", note=note)
            )
            return
        key = nir_key(name)
        result.metadata = {
            **result.metadata,
            "sad_deploy.name": name,
            "sad_deploy.source": node.source,
        }
        self.nodes[key] = result
        self.edges += [(s, key) for s in srcs]
        self.sources[name] = [key]
        self.exported.append(
            ExportedNode(name=name, op_type=op_type, nir_key=key, nir_type=type(result).__name__)
        )

    def _lower(self, node: Node) -> tuple[nir.NIRNode | FanIn, list[str]]:
        fn = NIR_EXPORTERS.get(type(node.op))
        if fn is None:
            raise ExportError(f"NIR has no primitive for {node.op.type_name}")
        result = fn(self.ctx, node)
        self._check_timing(node)
        is_sum = not isinstance(result, FanIn) and result.metadata.get(SUM_KEY) == "Add"
        if not isinstance(result, FanIn) and not is_sum and len(node.inputs) != 1:
            raise ExportError(
                f"NIR nodes have one input; {node.op.type_name} has {len(node.inputs)}"
            )
        srcs = [s for v in node.inputs for s in self._input(v, self.graph.meta(v))]
        if len(set(srcs)) != len(srcs):
            raise ExportError("the operands share a NIR source (a duplicate fan-in edge)")
        return result, srcs

    def output(self, key: str, value: str, what: str) -> str:
        """An Output node fed by the sources of ``value``."""
        out_key = key if key not in self.nodes else f"output:{key}"
        self.nodes[out_key] = nir.Output(
            output_type={"output": list(sample_shape(self.graph.meta(value)))},
            metadata={"sad_deploy.name": value, "sad_deploy.output": what},
        )
        self.edges += [(s, out_key) for s in self.sources[value]]
        return out_key

    def finish(self) -> list[str]:
        """Add Output nodes: the graph outputs computed in NIR, then the cut boundary."""
        outs = [
            self.output(nir_key(k), v, k)
            for k, v in self.graph.outputs.items()
            if v in self.computed
        ]
        cut = {c.name for c in self.cut}
        bound = dict.fromkeys(
            v
            for n in self.graph.nodes
            if n.name in cut
            for v in n.inputs
            if v in self.computed and v not in self.graph.outputs.values()
        )
        outs += [self.output(f"output:{nir_key(v)}", v, "cut") for v in bound]
        return outs


def export_nir(
    graph: Graph, path: str | Path | None = None, *, dt: float = 1.0, strict: bool = False
) -> tuple[nir.NIRGraph, ExportLog]:
    """The spiking part of ``graph`` as a NIR graph (written to ``path`` if given) and its log.

    Args:
        graph: a verified IR graph (fold BatchNorm into the convs first to export more).
        path: where to write the NIR HDF5 file, or None.
        dt: duration of one IR time step in the NIR time unit (tau_nir = tau_steps * dt).
        strict: raise ExportError listing every node NIR cannot express instead of cutting.
    """
    verify(graph)
    builder = _NirBuilder(graph, dt)
    for node in graph.nodes:
        builder.add(node)
    if strict and builder.cut:
        listing = "; ".join(f"%{c.name} ({c.op_type}): {c.reason}" for c in builder.cut)
        raise ExportError(
            f"NIR cannot express {len(builder.cut)} nodes: {listing}; "
            "export with strict=False to cut them out"
        )
    if not builder.computed:
        raise ExportError("no node of the graph has a NIR primitive; nothing to export")
    outputs = builder.finish()
    batch, steps = builder.timing or (1, 1)
    metadata = {
        "sad_deploy.dt": dt,
        "sad_deploy.batch": batch,
        "sad_deploy.steps": steps,
        "sad_deploy.discretisation": DISCRETISATION,
        "sad_deploy.reset": RESET_MODE,
    }
    try:
        nir_graph = nir.NIRGraph(nodes=builder.nodes, edges=builder.edges, metadata=metadata)
    except (ValueError, AssertionError) as exc:
        raise ExportError(f"NIR rejected the exported graph's types: {exc}") from None
    if path is not None:
        nir.write(str(path), nir_graph)
    log = ExportLog(
        path=None if path is None else str(path),
        dt=dt,
        discretisation=DISCRETISATION,
        reset_mode=RESET_MODE,
        firing_rule=FIRING_RULE,
        batch=batch,
        steps=steps,
        exported=builder.exported,
        cut=builder.cut,
        inputs=[k for k, n in builder.nodes.items() if isinstance(n, nir.Input)],
        outputs=outputs,
    )
    return nir_graph, log
