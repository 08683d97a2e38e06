"""The executor on a reduced-size official SAD (official architecture, slow): vs torch, the
integer reference, and an independent AC count."""

from __future__ import annotations

import pytest
import torch

from sad_deploy.executor import run
from sad_deploy.ir import Graph, SynapseOp
from sad_deploy.sad import SAD
from sad_deploy.tracing import trace
from tests.test_executor_helpers import assert_integer_program_exact, independent_events
from tests.test_passes_official import reduced
from tests.test_trace import FORWARD_KEYS, graph_inputs, scene, torch_reference

pytestmark = pytest.mark.slow
__all__ = ["reduced"]  # the module fixture, shared with test_passes_official

Inputs = dict[str, torch.Tensor]


@pytest.fixture(scope="module")
def case(reduced: SAD) -> tuple[Graph, Inputs, dict[str, torch.Tensor]]:
    s = scene(reduced)
    inputs = graph_inputs(reduced, s)
    return trace(reduced, inputs), inputs, torch_reference(reduced, s)


def test_dense_equals_torch_and_acs_equal_an_independent_count(
    case: tuple[Graph, Inputs, dict[str, torch.Tensor]],
) -> None:
    graph, inputs, ref = case
    synapse_inputs = sorted({n.inputs[0] for n in graph.nodes if isinstance(n.op, SynapseOp)})
    result = run(graph, inputs, record=synapse_inputs)
    for key in (*FORWARD_KEYS, "costvolume", "final_traj", "selected_traj"):
        assert torch.equal(result.outputs[key], ref[key]), key
    want = independent_events(graph, {k[1:]: v for k, v in result.recorded.items()})
    for name, events in want.items():
        counts = result.per_node[name]
        spike = graph.meta(graph.node(name).inputs[0]).kind == "spike"
        assert (counts.ac if spike else counts.mac_effective) == events, name
    assert result.total.ac > 0 and result.total.mac_effective > 0


def test_integer_program_equals_the_reference_in_both_backends_with_a_placement(
    case: tuple[Graph, Inputs, dict[str, torch.Tensor]],
) -> None:
    graph, inputs, _ = case
    assert_integer_program_exact(graph, inputs)
