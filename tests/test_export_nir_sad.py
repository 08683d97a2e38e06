"""IR -> NIR -> IR on the traced tiny SAD graph: the spiking part round-trips exactly.

The compiled tiny graph (DEFAULT_PIPELINE, then DEPLOY_LOWERING: BN folded) is exported whole;
NIR takes the part it can express (the encoder's conv/LIF/residual blocks, one batch and clock)
and cuts the rest.
The exported part, as an IR subgraph of the original, and the graph imported back from the
NIR file must give the executor's outputs bit for bit on the model's own intermediate values.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import nir
import pytest
import torch

from sad_deploy.executor import run as execute
from sad_deploy.export import ExportLog, export_nir, import_nir
from sad_deploy.interpret import interpret
from sad_deploy.ir import LIF, Graph, GraphInput, verify
from sad_deploy.passes import DEFAULT_PIPELINE, DEPLOY_LOWERING, eliminate_dead_code, run_passes
from sad_deploy.pipeline.inputs import graph_inputs
from sad_deploy.tracing import example_inputs, trace
from tests.test_export_onnx_sad import Tiny, load_tiny


@pytest.fixture(scope="module")
def tiny() -> Tiny:
    return load_tiny()


@pytest.fixture(scope="module")
def graph(tiny: Tiny) -> Graph:
    traced = trace(tiny.model, example_inputs(tiny.model.cfg))
    return run_passes(traced, (*DEFAULT_PIPELINE, *DEPLOY_LOWERING))


def subgraph(graph: Graph, names: set[str], outputs: dict[str, str] | None = None) -> Graph:
    """The nodes ``names`` of ``graph`` as a graph fed by their outside reads.

    Outputs default to the values read outside the set (or graph outputs), keyed by name.
    """
    # Neuron-group annotations may name nodes outside the set: the part starts unannotated.
    nodes = tuple(replace(n, group="") for n in graph.nodes if n.name in names)
    reads = dict.fromkeys(v for n in nodes for v in n.inputs if v not in names)
    if outputs is None:
        used = {v for n in graph.nodes if n.name not in names for v in n.inputs}
        used |= set(graph.outputs.values())
        outputs = {n.name: n.name for n in nodes if n.name in used}
    params = {p: graph.param(p) for n in nodes for p in n.op.param_refs().values()}
    part = Graph(
        nodes=nodes,
        inputs=tuple(GraphInput(v, graph.meta(v)) for v in reads),
        outputs=outputs,
        params=params,
    )
    verify(part)
    return part


def exported_part(graph: Graph, nir_graph: nir.NIRGraph, log: ExportLog) -> Graph:
    """The IR subgraph NIR took, with the NIR graph's Output nodes as its outputs."""
    outputs = {
        key: str(node.metadata["sad_deploy.name"])
        for key, node in nir_graph.nodes.items()
        if isinstance(node, nir.Output)
    }
    return subgraph(graph, {e.name for e in log.exported}, outputs)


def outside_reads(graph: Graph, names: set[str]) -> set[str]:
    """The values nodes ``names`` read from outside the set."""
    return {v for n in graph.nodes if n.name in names for v in n.inputs if v not in names}


BLOCKS = "encoder.patch_embed.ConvBlock2_"
"""Two SEW blocks of the encoder (6 LIFs, residual adds): the fast round-trip case."""


def values_at(tiny: Tiny, graph: Graph, names: set[str]) -> dict[str, torch.Tensor]:
    """The model's values (shipped scene, interpreter) read by ``names`` from outside them.

    Only the nodes those values depend on run (the graph pruned to them as outputs).
    """
    record = sorted(outside_reads(graph, names))
    prefix = eliminate_dead_code(graph.evolve(outputs={v: v for v in record}))
    return dict(interpret(prefix, graph_inputs(graph, tiny.sample, tiny.model.cfg)))


def assert_same_execution(values: dict[str, torch.Tensor], part: Graph, back: Graph) -> None:
    """The executor on ``part`` and on ``back``, fed the model's values at the cut, agree."""
    assert {i.name for i in back.inputs} == {i.name for i in part.inputs}
    assert set(back.outputs) == set(part.outputs)
    inputs = {i.name: values[i.name] for i in part.inputs}
    ref, got = execute(part, inputs), execute(back, inputs)
    fired = 0
    for key in part.outputs:
        assert torch.equal(got.outputs[key], ref.outputs[key]), key
        fired += int(bool(ref.outputs[key].any()))
    assert fired > 0
    assert got.total == ref.total and ref.total.ac > 0  # the same events were counted


def test_the_encoders_spiking_blocks_are_exported(graph: Graph) -> None:
    _, log = export_nir(graph)
    types = [e.op_type for e in log.exported]
    assert types.count("LIF") > 20 and types.count("Conv2d") > 20 and "Add" in types
    assert (log.batch, log.steps) == (18, 4)  # 3 frames x 6 cameras, T = 4
    assert all(e.name.startswith("encoder.") for e in log.exported)
    cut = {c.op_type for c in log.cut}
    assert {"BEVSplat", "TrajectoryCost", "Concat", "Mul", "MaxPool2d", "RepeatT"} <= cut
    assert any("differ from the exported part" in c.reason for c in log.cut)  # other clocks


def test_round_trip_of_two_encoder_blocks_preserves_the_executor(
    graph: Graph, tmp_path: Path
) -> None:
    """Two SEW blocks with the shipped weights, fed seeded random currents (fast)."""
    names = {n.name for n in graph.nodes if n.name.startswith(BLOCKS)}
    part = subgraph(graph, names)
    assert sum(isinstance(n.op, LIF) for n in part.nodes) == 6
    _, log = export_nir(part, tmp_path / "blocks.nir", strict=True)  # NIR expresses all of it
    assert {e.nir_type for e in log.exported if e.op_type == "Add"} == {"fan-in", "Scale"}
    back = import_nir(tmp_path / "blocks.nir")
    verify(back)
    g = torch.Generator().manual_seed(0)
    currents = {
        i.name: torch.randn((i.meta.steps, *i.meta.shape), generator=g) for i in part.inputs
    }
    assert_same_execution(currents, part, back)


@pytest.mark.slow
def test_round_trip_of_the_exported_part_preserves_the_executor(
    tiny: Tiny, graph: Graph, tmp_path: Path
) -> None:
    nir_graph, log = export_nir(graph, tmp_path / "tiny.nir")
    part = exported_part(graph, nir_graph, log)
    back = import_nir(tmp_path / "tiny.nir")
    verify(back)
    lifs = sum(e.op_type == "LIF" for e in log.exported)
    assert sum(n.op.type_name == "LIF" for n in back.nodes) == lifs
    values = values_at(tiny, graph, {e.name for e in log.exported})
    assert_same_execution(values, part, back)
