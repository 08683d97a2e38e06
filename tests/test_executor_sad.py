"""The executor on the whole tiny SAD graph (slow): vs torch, backends, independent ACs."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from sad_deploy.executor import run
from sad_deploy.ir import Graph, SynapseOp
from sad_deploy.sad import SAD, build_model
from sad_deploy.tracing import trace
from tests.test_executor_helpers import assert_integer_program_exact, independent_events
from tests.test_trace import FORWARD_KEYS, graph_inputs, scene, torch_reference

Inputs = dict[str, torch.Tensor]


@pytest.fixture(scope="module")
def tiny() -> SAD:
    torch.manual_seed(0)
    model = build_model("tiny")
    model.encoder_chunk = None  # the graph encodes all images as one batch
    for m in model.modules():  # spread BN so the spiking layers fire
        if isinstance(m, nn.BatchNorm2d) and m.running_var is not None:
            m.running_var.fill_(0.05)
    return model


@pytest.fixture(scope="module")
def case(tiny: SAD) -> tuple[Graph, Inputs, dict[str, torch.Tensor]]:
    s = scene(tiny)
    inputs = graph_inputs(tiny, s)
    return trace(tiny, inputs), inputs, torch_reference(tiny, s)


def _synapse_inputs(graph: Graph) -> list[str]:
    return sorted({n.inputs[0] for n in graph.nodes if isinstance(n.op, SynapseOp)})


@pytest.mark.slow
def test_dense_equals_torch_and_counts_equal_an_independent_count(
    case: tuple[Graph, Inputs, dict[str, torch.Tensor]],
) -> None:
    graph, inputs, ref = case
    result = run(graph, inputs, record=_synapse_inputs(graph))
    for key in (*FORWARD_KEYS, "costvolume", "final_traj", "selected_traj"):
        assert torch.equal(result.outputs[key], ref[key]), key
    want = independent_events(graph, {k[1:]: v for k, v in result.recorded.items()})
    spike_ac = mac_eff = 0
    for name, events in want.items():
        counts = result.per_node[name]
        if graph.meta(graph.node(name).inputs[0]).kind == "spike":
            assert counts.ac == events, name
            spike_ac += events
        else:
            assert counts.mac_effective == events, name
            mac_eff += events
    assert result.total.ac == spike_ac > 0 and result.total.mac_effective == mac_eff
    assert result.total.mac_dense > result.total.mac_effective
    assert result.host_flops > 0 and result.n_steps > 9


def _dyadic(graph: Graph) -> Graph:
    """Synapse weights rounded to k / 128: every spike-driven sum is exact in float32."""
    params = dict(graph.params)
    for node in graph.nodes:
        if isinstance(node.op, SynapseOp):
            for name in node.op.param_names():
                w = np.asarray(params[name], dtype=np.float32)
                params[name] = (np.round(w * 128) / 128).astype(np.float32)
    return graph.evolve(params=params)


@pytest.mark.slow
def test_backends_agree_bitwise_and_on_every_count_with_exact_sums(
    case: tuple[Graph, Inputs, dict[str, torch.Tensor]],
) -> None:
    graph, inputs, _ = case
    graph = _dyadic(graph)
    dense = run(graph, inputs)
    event = run(graph, inputs, backend="event")
    for key, value in dense.outputs.items():
        assert torch.equal(event.outputs[key], value), key
    assert dense.counts.cells == event.counts.cells
    assert dense.total.ac > 0 and dense.total.spikes > 0


@pytest.mark.slow
def test_event_backend_matches_torch_within_float_rounding(
    case: tuple[Graph, Inputs, dict[str, torch.Tensor]],
) -> None:
    graph, inputs, ref = case
    event = run(graph, inputs, backend="event")
    for key in (*FORWARD_KEYS, "costvolume"):
        scale = ref[key].abs().max().clamp(min=1e-6)
        assert ((event.outputs[key] - ref[key]).abs().max() / scale).item() <= 1e-4, key


@pytest.mark.slow
def test_integer_program_equals_the_reference_in_both_backends_with_a_placement(
    case: tuple[Graph, Inputs, dict[str, torch.Tensor]],
) -> None:
    # Its SEW residual streams stay float in the quantized program; the event backend once
    # summed their spike-driven convs in event order and drifted from the reference.
    graph, inputs, _ = case
    assert_integer_program_exact(graph, inputs)
