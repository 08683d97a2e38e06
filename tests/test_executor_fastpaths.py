"""The dense backend's fast paths: factored event counts, spike counts, in-place kernels."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from sad_deploy.executor import run
from sad_deploy.executor.counting import (
    binary_count,
    conv_fanout,
    conv_table,
    synapse_step_events,
)
from sad_deploy.executor.state import fires_only_where_driven, lif_advance, lif_step_into
from sad_deploy.interpret import interpret
from sad_deploy.ir import LIF, Add, BatchNorm, Conv2d, GraphBuilder, TensorMeta

CONVS = [  # (kernel, stride, padding, dilation, groups, size)
    (3, 1, 1, 1, 1, 9),
    (3, 2, 1, 1, 1, 10),
    (7, 2, 3, 1, 1, 13),
    (3, 1, 2, 2, 2, 8),
    (1, 2, 0, 1, 1, 7),
    (5, 3, 4, 2, 2, 11),
]


def _brute_fanout(op: Conv2d, weight: torch.Tensor, shape: tuple[int, ...]) -> torch.Tensor:
    """d/dx of sum(conv(x, 1[w != 0])): the synapses each input element reaches."""
    x = torch.zeros(1, *shape[1:], dtype=torch.float64, requires_grad=True)
    mask = (weight != 0).to(torch.float64)
    F.conv2d(x, mask, None, op.stride, op.padding, op.dilation, op.groups).sum().backward()
    assert x.grad is not None
    return x.grad[0].round().to(torch.int64)


@pytest.mark.parametrize("k, stride, pad, dil, groups, size", CONVS)
@pytest.mark.parametrize("batch", [1, 3, 300])
def test_factored_conv_events_equal_the_brute_force_count(
    k: int, stride: int, pad: int, dil: int, groups: int, size: int, batch: int
) -> None:
    gen = torch.Generator().manual_seed(k * 100 + size + batch)
    weight = torch.randn(4 * groups, 2, k, k, generator=gen)
    weight[torch.rand(weight.shape, generator=gen) < 0.3] = 0.0
    op = Conv2d(weight="w", stride=(stride, stride), padding=(pad, pad), dilation=(dil, dil),
                groups=groups)  # fmt: skip
    shape = (batch, 2 * groups, size, size + 1)
    fanout = _brute_fanout(op, weight, shape)
    assert torch.equal(conv_fanout(op, weight, shape), fanout)
    table = conv_table(op, weight, shape, 0)
    spikes = (torch.rand(shape, generator=gen) < 0.4).float()
    real = spikes * torch.randn(shape, generator=gen)
    for x, binary in ((spikes, True), (spikes, False), (real, False)):
        want = int(((x != 0).sum(0) * fanout).sum())
        assert synapse_step_events(table, x, binary) == want


@pytest.mark.parametrize("shape", [(7,), (3, 5000), (2, 3, 4, 4096), (1, 2, 70, 200)])
def test_binary_count_is_exact(shape: tuple[int, ...]) -> None:
    x = (torch.rand(shape, generator=torch.Generator().manual_seed(len(shape))) < 0.3).float()
    assert binary_count(x) == int(torch.count_nonzero(x))


@pytest.mark.parametrize("tau, threshold, v0_scale", [(2.0, 1.0, 0.9), (1.0, 0.5, 0.4)])
def test_a_driven_lif_fires_only_where_its_input_is_non_zero(
    tau: float, threshold: float, v0_scale: float
) -> None:
    op = LIF(tau=tau, v_threshold=threshold, v_reset=0.0, decay_input=True)
    gen = torch.Generator().manual_seed(1)
    v = torch.rand(64, 64, generator=gen) * v0_scale * threshold * 2 - v0_scale * threshold
    assert fires_only_where_driven(op, v)
    for _ in range(12):
        x = torch.randn(64, 64, generator=gen) * 2
        x[torch.rand(64, 64, generator=gen) < 0.5] = 0.0
        _, v, fired = lif_advance(op, x, v)
        assert not bool((fired & (x == 0)).any())


def test_the_driven_shortcut_is_refused_where_it_could_fail() -> None:
    sad = LIF(tau=2.0, v_threshold=1.0, v_reset=0.0, decay_input=True)
    assert not fires_only_where_driven(sad, torch.tensor([0.5, 1.0]))  # V_0 at the threshold
    assert not fires_only_where_driven(LIF(tau=0.5, v_threshold=1.0, v_reset=0.0), None)
    assert not fires_only_where_driven(LIF(tau=2.0, v_threshold=-0.1, v_reset=0.0), None)
    assert not fires_only_where_driven(LIF(tau=2.0, v_threshold=1.0, v_reset=None), None)


def test_lif_step_into_matches_lif_advance_bitwise() -> None:
    op = LIF(tau=2.0, v_threshold=1.0, v_reset=0.0, decay_input=True)
    gen = torch.Generator().manual_seed(2)
    x = torch.randn(5, 16, 16, generator=gen) * 2
    x[0, :3] = float("nan")
    x[1, 3:5] = float("inf")
    v_ref, v_new = None, None
    scratch, out = torch.empty(16, 16), x.clone()
    for t in range(5):
        s, v_ref, _ = lif_advance(op, x[t].clone(), v_ref)
        v_new = lif_step_into(op, out[t], v_new, out[t], scratch)  # in place over its input
        assert torch.equal(out[t], s)
        assert v_new.numpy().tobytes() == v_ref.numpy().tobytes()


def _bn(b: GraphBuilder, c: int) -> BatchNorm:
    rng = np.random.default_rng(0)
    for name, value in (
        ("weight", 1 + 0.1 * rng.standard_normal(c)), ("bias", 0.1 * rng.standard_normal(c)),
        ("mean", 0.1 * rng.standard_normal(c)), ("var", 1 + rng.random(c)),
    ):  # fmt: skip
        b.param(f"bn.{name}", value.astype(np.float32))
    return BatchNorm(running_mean="bn.mean", running_var="bn.var", weight="bn.weight",
                     bias="bn.bias")  # fmt: skip


def test_in_place_kernels_never_touch_values_read_elsewhere() -> None:
    """conv -> BN -> LIF -> add(conv) -> add(x): the temporaries are overwritten, while the
    conv output that two nodes read and the graph output read by a node stay intact."""
    b = GraphBuilder()
    x = b.input("x", TensorMeta((2, 3, 6, 6), "float32", "real", 4))
    b.param("w", np.random.default_rng(1).standard_normal((3, 3, 3, 3)).astype(np.float32))
    conv = b.add("conv", Conv2d(weight="w", padding=(1, 1)), [x])
    bn = b.add("bn", _bn(b, 3), [conv])
    s = b.add("lif", LIF(), [bn])
    y = b.add("y", Add(), [s, conv])  # conv has two readers (bn and y)
    z = b.add("z", Add(), [y, x])
    b.output("conv", conv)
    b.output("z", z)
    graph = b.build()
    inputs = {"x": torch.randn(4, 2, 3, 6, 6, generator=torch.Generator().manual_seed(3)) * 3}
    kept = inputs["x"].clone()
    want = interpret(graph, inputs)
    got = run(graph, inputs).outputs
    assert torch.equal(inputs["x"], kept)
    assert torch.equal(got["conv"], want["conv"]) and torch.equal(got["z"], want["z"])
