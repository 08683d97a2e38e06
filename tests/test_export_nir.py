"""NIR export and import: round trips preserve interpreter outputs; foreign NIR graphs import."""

from __future__ import annotations

import itertools
from dataclasses import replace
from pathlib import Path
from typing import Any, cast

import nir
import numpy as np
import pytest
import torch

from sad_deploy.errors import ExportError, UnsupportedOpError
from sad_deploy.executor import run as execute
from sad_deploy.export import export_nir, import_nir
from sad_deploy.hwprofile import load_profile
from sad_deploy.interpret import interpret
from sad_deploy.ir import (
    LIF,
    Add,
    AvgPool2d,
    Conv2d,
    Graph,
    GraphBuilder,
    Heaviside,
    Linear,
    Reshape,
    TensorMeta,
    arrays_equal,
    examples,
    verify,
)
from sad_deploy.partition import partition
from sad_deploy.passes import run_passes
from sad_deploy.pipeline.inputs import calibrate
from sad_deploy.quantize import quantization_report, quantize_graph


def _spiking_graph() -> Graph:
    """conv -> LIF -> conv + residual (fan-in) -> LIF -> avgpool -> flatten -> linear -> LIF."""
    rng = np.random.default_rng(0)
    b = GraphBuilder()
    x = b.input("x", TensorMeta((1, 2, 8, 8), "float32", "spike", 5))
    b.param("c1.w", (rng.standard_normal((4, 2, 3, 3)) * 1.5).astype(np.float32))
    b.param("c1.b", (rng.standard_normal(4) * 0.1).astype(np.float32))
    b.param("c2.w", (rng.standard_normal((4, 4, 3, 3)) * 0.8).astype(np.float32))
    b.param("fc.w", (rng.standard_normal((3, 64)) * 0.3).astype(np.float32))
    b.param("fc.b", (2.5 + rng.standard_normal(3) * 0.1).astype(np.float32))
    s1 = b.add("blk/lif1", LIF(), [b.add("blk/conv1", Conv2d("c1.w", "c1.b", padding=(1, 1)), [x])])
    c2 = b.add("blk/conv2", Conv2d("c2.w", padding=(1, 1)), [s1])
    s2 = b.add("lif2", LIF(tau=3.0, v_threshold=0.3), [b.add("res", Add(), [c2, s1])])
    pool = b.add("pool", AvgPool2d(kernel_size=(2, 2), stride=(2, 2)), [s2])
    flat = b.add("flat", Reshape(shape=(1, 64)), [pool])
    fc = b.add("fc", Linear("fc.w", "fc.b"), [flat])
    b.output("spikes", b.add("lif3", LIF(tau=1.5, decay_input=False, v_reset=-0.1), [fc]))
    b.output("gate", b.add("gate", Heaviside(threshold=0.2), [fc]))
    return b.build()


def _spikes_in(graph: Graph, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        i.name: (torch.rand((i.meta.steps, *i.meta.shape), generator=g) < 0.4).float()
        if i.meta.steps > 1
        else torch.randn(i.meta.shape, generator=g)
        for i in graph.inputs
    }


def test_round_trip_of_a_spiking_graph_is_exact(tmp_path: Path) -> None:
    graph = _spiking_graph()
    _, log = export_nir(graph, tmp_path / "net.nir")
    assert log.cut == [] and log.steps == 5 and log.batch == 1
    assert [e.nir_type for e in log.exported if e.name == "res"] == ["fan-in"]
    back = import_nir(tmp_path / "net.nir")
    verify(back)
    assert sorted(n.name for n in back.nodes if n.op.type_name != "Add") == sorted(
        n.name for n in graph.nodes if n.op.type_name != "Add"
    )
    for node in back.nodes:  # same op params; weights equal by value under their new names
        if node.op.type_name == "Add":
            continue
        orig = graph.node(node.name).op
        refs = orig.param_refs()
        assert replace(cast(Any, node.op), **refs) == orig, node.name
        for field, name in refs.items():
            assert arrays_equal(back.param(getattr(node.op, field)), graph.param(name))
    inputs = _spikes_in(graph)
    ref, got = interpret(graph, inputs), interpret(back, inputs)
    assert ref["spikes"].any()
    for key in ("spikes", "gate"):
        assert torch.equal(ref[key], got[key]), key
    lif2 = next(n for n in back.nodes if n.name == "lif2")
    assert back.meta(lif2.inputs[0]).shape == (1, 4, 8, 8)  # the fan-in Add was rebuilt


def test_round_trip_with_cuts_preserves_the_interpreter() -> None:
    graph = examples.conv_bn_lif_graph()
    nir_graph, log = export_nir(graph)
    assert {c.name: c.op_type for c in log.cut} == {"bn1": "BatchNorm", "mean": "MeanT"}
    assert "fold_batchnorm" not in log.text() and "CUT bn1" in log.text()
    lif = nir_graph.nodes["lif1"]
    assert lif.metadata["sad_deploy.reset"] == "hard" and np.all(lif.r == 1.0)
    back = import_nir(nir_graph)
    x = torch.randn(4, 1, 2, 6, 6, generator=torch.Generator().manual_seed(1))
    ref = interpret(graph, {"x": x}, record=["bn1", "add", "conv1"])
    got = interpret(back, {"x": x, "bn1": ref["%bn1"]})
    assert torch.equal(got["output:add"], ref["%add"])
    assert torch.equal(got["output:conv1"], ref["%conv1"])


def test_strict_export_names_every_unsupported_node() -> None:
    with pytest.raises(ExportError, match=r"%bn1 \(BatchNorm\).*%mean \(MeanT\)"):
        export_nir(examples.conv_bn_lif_graph(), strict=True)


def test_soft_reset_lif_is_cut_with_the_reason() -> None:
    b = GraphBuilder()
    x = b.input("x", TensorMeta((1, 4), "float32", "real", 3))
    b.param("w", np.eye(4, dtype=np.float32))
    b.output("s", b.add("lif", LIF(v_reset=None), [b.add("fc", Linear("w"), [x])]))
    _, log = export_nir(b.build())
    (cut,) = log.cut
    assert cut.name == "lif" and "soft-reset" in cut.reason


def _nir_conv_snn() -> nir.NIRGraph:
    rng = np.random.default_rng(3)
    n = (4, 6, 6)
    lif = {
        "tau": np.full(n, 2.0),
        "r": np.ones(n),
        "v_leak": np.zeros(n),
        "v_threshold": np.ones(n),
    }
    fc_n = (3,)
    nodes = {
        "input": nir.Input(input_type={"input": np.array([2, 6, 6])}),
        "conv": nir.Conv2d(
            (6, 6),
            rng.standard_normal((4, 2, 3, 3)).astype(np.float32) * 1.5,
            1,
            1,
            1,
            1,
            np.zeros(4, np.float32),
        ),
        "lif1": nir.LIF(**{k: v.copy() for k, v in lif.items()}),
        "pool": nir.SumPool2d(np.array([2, 2]), np.array([2, 2]), np.array([0, 0])),
        "flat": nir.Flatten(input_type={"input": np.array([4, 3, 3])}, start_dim=0),
        "fc": nir.Affine(
            rng.standard_normal((3, 36)).astype(np.float32), np.full(3, 0.1, np.float32)
        ),
        "lif2": nir.LIF(
            tau=np.full(fc_n, 4.0),
            r=np.full(fc_n, 2.0),
            v_leak=np.full(fc_n, 0.5),
            v_threshold=np.ones(fc_n),
            v_reset=np.zeros(fc_n),
        ),
        "output": nir.Output(output_type={"output": np.array([3])}),
    }
    order = list(nodes)
    return nir.NIRGraph(nodes=nodes, edges=list(itertools.pairwise(order)))


def _euler_lif(x: torch.Tensor, tau: float, r: float, v_leak: float, v_th: float) -> torch.Tensor:
    """Forward-Euler NIR LIF with dt = 1 and reset to 0 (the importer's stated discretisation)."""
    v, out = torch.zeros_like(x[0]), []
    for x_t in x:
        v = v + ((v_leak - v) + r * x_t) / tau
        s = (v - v_th >= 0).float()
        out.append(s)
        v = v * (1 - s)
    return torch.stack(out)


def test_conv_snn_written_in_nir_imports_verifies_and_runs() -> None:
    source = _nir_conv_snn()
    graph = import_nir(source, steps=6, batch=2, input_kind="spike")
    verify(graph)
    types = [n.op.type_name for n in graph.nodes]
    assert types == ["Conv2d", "LIF", "Conv2d", "Reshape", "Linear", "Affine", "LIF"]
    x = (torch.rand(6, 2, 2, 6, 6, generator=torch.Generator().manual_seed(0)) < 0.5).float()
    got = interpret(graph, {"input": x})["output"]
    w = torch.from_numpy(source.nodes["conv"].weight)
    h = torch.nn.functional.conv2d(x.flatten(0, 1), w, padding=1).unflatten(0, (6, 2))
    s1 = _euler_lif(h, 2.0, 1.0, 0.0, 1.0)
    pooled = torch.nn.functional.avg_pool2d(s1.flatten(0, 1), 2).unflatten(0, (6, 2)) * 4
    fc = source.nodes["fc"]
    y = pooled.flatten(2) @ torch.from_numpy(fc.weight).T + torch.from_numpy(fc.bias)
    want = _euler_lif(y, 4.0, 2.0, 0.5, 1.0)
    assert want.any()
    assert torch.equal(got, want)


def test_conv_snn_written_in_nir_compiles_through_every_stage() -> None:
    """The compile stages on a foreign network: passes, calibrate, partition, quantize, execute."""
    graph = run_passes(import_nir(_nir_conv_snn(), steps=6, batch=2, input_kind="spike"))
    x = (torch.rand(6, 2, 2, 6, 6, generator=torch.Generator().manual_seed(0)) < 0.5).float()
    inputs = {"input": x}
    calib = calibrate(graph, inputs)
    assert set(calib.firing_rates) == {"lif1", "lif2"} and calib.firing_rates["lif1"] > 0
    profile = load_profile("loihi2")
    placement = partition(graph, profile, rates=dict(calib.firing_rates))
    assert placement.cores_used >= 1 and not placement.host_groups
    assert {"lif1", "lif2"} <= set(placement.node_group.values())
    qgraph = quantize_graph(graph, profile, [inputs])
    assert not qgraph.is_identity and {"conv", "lif1", "fc", "lif2"} <= set(qgraph.specs)
    floats = execute(graph, inputs, placement=placement, profile=profile)
    assert torch.equal(floats.outputs["output"], interpret(graph, inputs)["output"])
    ints = execute(qgraph, inputs, placement=placement, profile=profile)
    out = ints.outputs["output"]
    assert out.shape == (6, 2, 3) and set(out.unique().tolist()) <= {0.0, 1.0}
    assert ints.total.ac > 0 and ints.total.spikes > 0 and ints.total.neuron_updates_active > 0
    report = quantization_report(qgraph, graph, inputs)
    assert report.min_spike_agreement > 0.9  # the integer run is the float network's


def test_fan_in_becomes_add_nodes() -> None:
    n = np.array([3])
    ones = np.ones(3)
    nodes = {
        "a": nir.Input(input_type={"input": n}),
        "b": nir.Input(input_type={"input": n}),
        "lif": nir.LIF(tau=ones * 2, r=ones, v_leak=ones * 0, v_threshold=ones),
        "out": nir.Output(output_type={"output": n}),
    }
    graph = import_nir(
        nir.NIRGraph(nodes=nodes, edges=[("a", "lif"), ("b", "lif"), ("lif", "out")]), steps=2
    )
    add = next(node for node in graph.nodes if node.op.type_name == "Add")
    assert add.inputs == ("a", "b") and graph.node("lif").inputs == (add.name,)


def test_unsupported_nir_nodes_and_cycles_are_refused() -> None:
    n = np.array([2])
    nodes = {
        "in": nir.Input(input_type={"input": n}),
        "if": nir.IF(r=np.ones(2), v_threshold=np.ones(2), v_reset=np.zeros(2)),
        "out": nir.Output(output_type={"output": n}),
    }
    with pytest.raises(UnsupportedOpError, match="IF"):
        import_nir(nir.NIRGraph(nodes=nodes, edges=[("in", "if"), ("if", "out")]), steps=2)
    with pytest.raises(UnsupportedOpError, match="tau differs"):
        nodes["if"] = nir.LIF(
            tau=np.array([1.0, 2.0]), r=np.ones(2), v_leak=np.zeros(2), v_threshold=np.ones(2)
        )
        import_nir(nir.NIRGraph(nodes=nodes, edges=[("in", "if"), ("if", "out")]), steps=2)
