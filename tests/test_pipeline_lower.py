"""The deployment lowering (BN folded) and ``measure_fold``'s per-layer flip counts."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from sad_deploy.errors import PassError
from sad_deploy.interpret import compare_outputs, interpret
from sad_deploy.ir import BatchNorm, Conv2d, Graph, NeuronOp, verify
from sad_deploy.ir.builder import rewrite
from sad_deploy.ir.examples import conv_bn_lif_graph, every_op_graph
from sad_deploy.ir.tensor import to_numpy
from sad_deploy.passes import DEFAULT_PIPELINE, group_neurons, run_passes
from sad_deploy.pipeline.lower import lower, measure_fold
from tests.test_interpret import random_inputs


def _spiking(graph: Graph) -> list[str]:
    return [n.name for n in graph if isinstance(n.op, NeuronOp) and n.meta.kind == "spike"]


def _scaled_convs(graph: Graph, factor: float) -> Graph:
    """Every Conv2d weight times ``factor``: a stand-in lowering that surely flips spikes."""
    params = {
        n.op.weight: (to_numpy(graph.param(n.op.weight)) * factor).astype(np.float32)
        for n in graph
        if isinstance(n.op, Conv2d)
    }
    return rewrite(graph, params=params)


def test_lower_folds_every_batchnorm_and_keeps_the_groups_valid() -> None:
    graph = run_passes(every_op_graph())
    assert any(isinstance(n.op, BatchNorm) for n in graph)
    lowered = lower(graph)
    verify(lowered)
    assert not any(isinstance(n.op, BatchNorm) for n in lowered)
    assert _spiking(lowered) == _spiking(graph)
    groups = {n.name: n.group for n in lowered}
    assert groups == {n.name: n.group for n in graph if n.name in groups}
    ungrouped = lowered.evolve(nodes=tuple(dataclasses.replace(n, group="") for n in lowered))
    assert group_neurons(ungrouped) == lowered  # grouping the lowered graph afresh: the same
    assert any(groups.values())


@pytest.mark.parametrize("factor", [1.0, 1.3])
def test_measure_fold_counts_what_recorded_runs_count(factor: float) -> None:
    graph = run_passes(every_op_graph())
    other = _scaled_convs(lower(graph), factor)
    inputs = random_inputs(graph, seed=5, scale=2.0)
    effect = measure_fold(graph, other, inputs)
    layers = _spiking(graph)
    report = compare_outputs(
        interpret(graph, inputs, record=layers), interpret(other, inputs, record=layers), graph
    )
    assert [x.node for x in effect.layers] == layers
    for x in effect.layers:
        d = report[f"%{x.node}"]
        assert (x.flipped, x.spikes) == (d.flips, d.numel), x.node
    assert effect.flipped == sum(report[f"%{n}"].flips for n in layers)
    assert effect.spikes == sum(report[f"%{n}"].numel for n in layers)
    assert effect.output_rel_error == report.max_rel_error
    assert effect.batchnorms_folded == sum(isinstance(n.op, BatchNorm) for n in graph)
    if factor != 1.0:  # scaled weights: spikes flip, and the worst layer is the largest fraction
        worst = effect.worst
        assert worst is not None and effect.flipped > 0 and effect.worst_output is not None
        assert worst.fraction == max(x.fraction for x in effect.layers)
        assert worst.node in effect.format() and f"{effect.flipped:,}" in effect.summary()


def test_measure_fold_of_a_graph_against_itself_flips_nothing() -> None:
    graph = run_passes(conv_bn_lif_graph(steps=4))
    x = torch.randn(4, 1, 2, 6, 6, generator=torch.Generator().manual_seed(0))
    effect = measure_fold(graph, graph, {"x": x})
    assert effect.flipped == 0 and effect.spikes == 4 * 2 * 6 * 6 and effect.worst is None
    assert effect.output_rel_error == 0.0 and effect.worst_output is None
    assert effect.plan_l2_m is None  # no planner in this graph
    assert "no layer flips" in effect.summary()


def test_measure_fold_refuses_graphs_with_different_neurons() -> None:
    graph = run_passes(every_op_graph())
    spiking = _spiking(graph)
    fewer = graph.evolve(outputs={"only": spiking[0]})
    fewer = run_passes(fewer, DEFAULT_PIPELINE[:1])  # dead code gone: the later neurons too
    with pytest.raises(PassError, match="changed the spiking neuron nodes"):
        measure_fold(graph, fewer, random_inputs(graph))
