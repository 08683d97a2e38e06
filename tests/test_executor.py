"""The executor on small graphs: outputs vs the interpreter; counts vs hand and independent ones."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sad_deploy.counts import HOST
from sad_deploy.errors import ExecutionError
from sad_deploy.executor import BACKENDS, Backend, run
from sad_deploy.executor.schedule import global_starts
from sad_deploy.interpret import interpret
from sad_deploy.ir import LIF, Cast, Conv2d, GraphBuilder, Linear, TensorMeta
from sad_deploy.ir.examples import conv_bn_lif_graph, every_op_graph
from tests.test_executor_helpers import independent_events, two_layer_graph


def _every_op_inputs(seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    eye = torch.eye(3).expand(1, 1, 2, 3, 3).clone()
    eye[..., :2, 2] = 3.5
    ext = torch.eye(4).expand(1, 1, 2, 4, 4).clone()
    ext[..., 2, 3] = 0.0
    return {
        "image": torch.randn(2, 3, 8, 8, generator=g) * 2,
        "intrinsics": eye,
        "extrinsics": ext,
        "egomotion": torch.zeros(1, 1, 6),
        "trajectories": torch.randn(1, 5, 2, 2, generator=g),
        "target": torch.zeros(1, 2),
        # Row 0 is never read; row 1 is a 1.5 m step turning right by 0.05 rad.
        "past_egomotion": torch.tensor([[[9.0] * 6, [0.1, 1.5, 0.0, 0.0, 0.0, -0.05]]]),
        "h0": torch.randn(1, 4, generator=g),
    }


def _spike_conv_graph(weight: np.ndarray, stride: int, pad: int, size: int) -> GraphBuilder:
    b = GraphBuilder()
    b.input("s", TensorMeta((1, weight.shape[1], size, size), "float32", "spike"))
    b.param("w", weight)
    conv = Conv2d(weight="w", stride=(stride, stride), padding=(pad, pad))
    b.output("y", b.add("conv", conv, ["s"]))
    return b


@pytest.mark.parametrize("backend", BACKENDS)
def test_hand_computed_3x3_stride2_padded_conv(backend: Backend) -> None:
    # Along an axis of 5 with pad 1, stride 2, k 3, positions 0..4 reach 1, 2, 1, 2, 1 outputs.
    weight = np.ones((2, 1, 3, 3), np.float32)
    weight[1, 0, 1, 1] = 0.0  # no synapse: the centre tap of output channel 1
    spikes = torch.zeros(1, 1, 5, 5)
    for h, w in ((0, 0), (2, 2), (4, 4), (1, 3)):
        spikes[0, 0, h, w] = 1.0
    graph = _spike_conv_graph(weight, 2, 1, 5).build()
    result = run(graph, {"s": spikes}, backend=backend)
    # (0,0), (2,2), (4,4) reach 1 x 1 positions, (1,3) 2 x 2; x 2 channels = 14; the three
    # even positions only use the centre tap, missing in channel 1: 14 - 3 = 11.
    assert result.total.ac == 11
    assert result.total.mac_dense == 0
    assert torch.equal(result.outputs["y"], interpret(graph, {"s": spikes})["y"])


def test_dilated_grouped_conv_counts_match_the_independent_counter() -> None:
    rng = np.random.default_rng(1)
    weight = rng.standard_normal((6, 2, 3, 3)).astype(np.float32)
    weight[0, 1] = 0.0
    b = GraphBuilder()
    b.input("s", TensorMeta((2, 4, 9, 7), "float32", "spike"))
    b.param("w", weight)
    conv = Conv2d(weight="w", stride=(2, 1), padding=(2, 1), dilation=(2, 3), groups=2)
    b.output("y", b.add("conv", conv, ["s"]))
    graph = b.build()
    s = (torch.rand(2, 4, 9, 7, generator=torch.Generator().manual_seed(2)) < 0.3).float()
    want = independent_events(graph, {"s": s})["conv"]
    for backend in BACKENDS:
        got = run(graph, {"s": s}, backend=backend)
        assert got.total.ac == want
        ref = interpret(graph, {"s": s})["y"]
        assert torch.allclose(got.outputs["y"], ref, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("backend", BACKENDS)
def test_outputs_equal_the_interpreter_on_every_op_graph(backend: Backend) -> None:
    graph = every_op_graph()
    inputs = _every_op_inputs()
    ref = interpret(graph, inputs, record="all")
    got = run(graph, inputs, backend=backend, record="all")
    assert set(got.outputs) == set(ref)
    for key, value in ref.items():
        name = graph.outputs.get(key, key.removeprefix("%"))
        if backend == "dense" or graph.meta(name).kind == "spike":
            assert torch.equal(got.outputs[key], value), key
        else:  # event sums in another order: last bits only
            assert torch.allclose(got.outputs[key], value, rtol=1e-5, atol=1e-6), key


def test_backends_agree_on_every_count_cell() -> None:
    graph = every_op_graph()
    inputs = _every_op_inputs(3)
    dense, event = (run(graph, inputs, backend=b) for b in BACKENDS)
    assert dense.counts.cells == event.counts.cells
    assert dense.total.neuron_updates > 0 and dense.total.host_flops > 0


def test_ac_and_effective_macs_equal_the_independent_count() -> None:
    graph = two_layer_graph()
    x = torch.randn(3, 1, 2, 16, 16, generator=torch.Generator().manual_seed(0)) * 2
    for backend in BACKENDS:
        result = run(graph, {"x": x}, backend=backend, record="all")
        values = {k[1:]: v for k, v in result.outputs.items() if k.startswith("%")}
        want = independent_events(graph, values)
        for name, events in want.items():
            counts = result.per_node[name]
            spike = graph.meta(graph.node(name).inputs[0]).kind == "spike"
            assert (counts.ac if spike else counts.mac_effective) == events, name
        assert result.per_node["c2"].ac > 0  # the test exercises spike input
        c1 = graph.node("c1")
        assert result.per_node["c1"].mac_dense == 3 * c1.meta.numel * 2 * 9


def test_neuron_counts_are_complete_per_step() -> None:
    graph = conv_bn_lif_graph()
    x = torch.randn(4, 1, 2, 6, 6, generator=torch.Generator().manual_seed(4))
    result = run(graph, {"x": x}, record=("lif1",))
    lif = result.per_node["lif1"]
    assert lif.neuron_updates == 4 * 72
    assert lif.spikes == int(result.outputs["%lif1"].sum())
    assert set(result.per_step) <= set(range(result.n_steps))


def test_state_is_explicit_and_resumable() -> None:
    b = GraphBuilder()
    b.input("x", TensorMeta((1, 3, 4, 4), "float32", "real", 2))
    b.output("s", b.add("lif", LIF(), ["x"]))
    half = b.build()
    b = GraphBuilder()
    b.input("x", TensorMeta((1, 3, 4, 4), "float32", "real", 4))
    b.output("s", b.add("lif", LIF(), ["x"]))
    whole = b.build()
    x = torch.rand(4, 1, 3, 4, 4, generator=torch.Generator().manual_seed(5)) * 1.5
    first = run(half, {"x": x[:2]})
    second = run(half, {"x": x[2:]}, state=first.state)
    full = run(whole, {"x": x})
    assert torch.equal(torch.cat([first.outputs["s"], second.outputs["s"]]), full.outputs["s"])
    assert torch.equal(second.state["lif"], full.state["lif"])
    with pytest.raises(ExecutionError, match="initial state"):
        run(half, {"x": x[:2]}, state={"lif": torch.zeros(3)})


def test_schedule_pipelines_neuron_layers() -> None:
    starts = global_starts(two_layer_graph())
    assert starts["lif1"] == 0 and starts["c2"] == 1 and starts["lif2"] == 1
    assert starts["c3"] == 2 and starts["mean"] == starts["fc"] + 2


def test_host_ops_count_flops_on_the_host_only() -> None:
    graph = every_op_graph()
    result = run(graph, _every_op_inputs())
    assert result.host_flops == result.per_core[HOST].host_flops > 0
    assert all(c.host_flops == 0 for k, c in result.per_core.items() if k is not HOST)
    assert result.total.packets == 0  # no placement: no routing
    assert result.total.host_bytes_in > 0 and result.total.host_bytes_out > 0


def test_linear_on_spikes_counts_nonzero_weights() -> None:
    b = GraphBuilder()
    b.input("s", TensorMeta((3, 4), "float32", "spike"))
    w = np.arange(20, dtype=np.float32).reshape(5, 4)  # w[0, 0] == 0: one missing synapse
    b.param("w", w)
    b.output("y", b.add("fc", Linear(weight="w"), ["s"]))
    graph = b.build()
    s = torch.tensor([[1.0, 0, 0, 1], [0, 0, 0, 0], [1, 1, 0, 0]])
    for backend in BACKENDS:
        result = run(graph, {"s": s}, backend=backend)
        assert result.total.ac == (4 + 5) + 0 + (4 + 5)
        assert torch.equal(result.outputs["y"], interpret(graph, {"s": s})["y"])


def test_bad_backend_and_inputs_are_refused() -> None:
    graph = conv_bn_lif_graph()
    with pytest.raises(ExecutionError, match="backend"):
        run(graph, {"x": torch.zeros(4, 1, 2, 6, 6)}, backend="fast")  # type: ignore[arg-type]
    with pytest.raises(ExecutionError, match="missing"):
        run(graph, {})


def test_spikes_never_overwrite_memory_they_do_not_own() -> None:
    # Cast to the same dtype returns the caller's tensor itself; the LIF reads it as its only
    # reader, so only the ownership check keeps the caller's input intact.
    b = GraphBuilder()
    b.input("x", TensorMeta((1, 3, 4, 4), "float32", "real", 3))
    b.output("s", b.add("lif", LIF(), [b.add("cast", Cast(dtype="float32"), ["x"])]))
    graph = b.build()
    x = torch.rand(3, 1, 3, 4, 4, generator=torch.Generator().manual_seed(6)) * 3
    before = x.clone()
    result = run(graph, {"x": x})
    assert torch.equal(x, before)
    assert torch.equal(result.outputs["s"], interpret(graph, {"x": before})["s"])
