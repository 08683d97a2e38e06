"""Shared graph builders and an independent event counter for the executor tests."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from sad_deploy.ir import (
    LIF,
    Add,
    BatchNorm,
    Conv2d,
    Graph,
    GraphBuilder,
    Linear,
    MeanT,
    Reshape,
    TensorMeta,
)
from sad_deploy.ir.ops_synapse import SynapseOp


def dyadic(rng: np.random.Generator, *shape: int, scale: int = 8) -> np.ndarray:
    """Weights k / 64 with small |k|: every partial sum is exact in float32."""
    return (rng.integers(-scale, scale + 1, size=shape) / 64.0).astype(np.float32)


def two_layer_graph(steps: int = 3, size: int = 16, seed: int = 0, exact: bool = False) -> Graph:
    """x -> conv -> LIF -> conv(3x3, s2, p1) -> BN -> LIF -> conv1x1 -> LIF -> linear -> mean."""
    rng = np.random.default_rng(seed)

    def w(*shape: int) -> np.ndarray:
        if exact:
            return dyadic(rng, *shape)
        return (rng.standard_normal(shape) * 0.4).astype(np.float32)

    b = GraphBuilder()
    x = b.input("x", TensorMeta((1, 2, size, size), "float32", "real", steps))
    b.param("c1.w", w(8, 2, 3, 3))
    b.param("c2.w", w(8, 8, 3, 3))
    b.param("c3.w", w(4, 8, 1, 1))
    b.param("fc.w", w(5, 4 * (size // 2) ** 2))
    for k, v in (("mean", 0.0), ("var", 1.0), ("g", 1.0), ("b", 0.25)):
        b.param(f"bn.{k}", np.full(8, v, np.float32))
    h = b.add("c1", Conv2d(weight="c1.w", padding=(1, 1)), [x])
    s1 = b.add("lif1", LIF(), [h])
    h = b.add("c2", Conv2d(weight="c2.w", stride=(2, 2), padding=(1, 1)), [s1])
    bn = BatchNorm(running_mean="bn.mean", running_var="bn.var", weight="bn.g", bias="bn.b")
    s2 = b.add("lif2", LIF(), [b.add("bn", bn, [h])])
    s3 = b.add("lif3", LIF(), [b.add("c3", Conv2d(weight="c3.w"), [s2])])
    flat = b.add("flat", Reshape(shape=(1, 4 * (size // 2) ** 2)), [s3])
    b.output("rate", b.add("mean", MeanT(), [b.add("fc", Linear(weight="fc.w"), [flat])]))
    b.output("spikes", s3)
    return b.build()


def independent_events(graph: Graph, values: dict[str, torch.Tensor]) -> dict[str, int]:
    """NeuroBench-style: per synapse node, sum of conv(1[x != 0], 1[w != 0]) over all steps.

    ``values`` maps value names to tensors in the external layout (as ``run`` records them).
    """
    out: dict[str, int] = {}
    for node in graph.nodes:
        if not isinstance(node.op, SynapseOp):
            continue
        x = values[node.inputs[0]]
        x = x if graph.meta(node.inputs[0]).steps > 1 else x.unsqueeze(0)
        nz = (x != 0).double().flatten(0, 1)
        op = node.op
        assert isinstance(op, Conv2d | Linear)
        mask = (torch.as_tensor(np.asarray(graph.params[op.weight])) != 0).double()
        if isinstance(op, Conv2d):
            y = F.conv2d(nz, mask, None, op.stride, op.padding, op.dilation, op.groups)
        else:
            y = F.linear(nz, mask)
        out[node.name] = int(y.sum().item())
    return out


def split_conv_graph(cin: int = 16, size: int = 6, steps: int = 3, seed: int = 0) -> Graph:
    """x -> LIF -> 3x3 conv cin->4 + (x -> LIF -> 1x1 conv) + real host residual -> LIF.

    Shaped like ``test_partition_split.wide_conv_graph`` (fan-in cin * 9 + cin + 1 per
    neuron, so a small-fan-in core needs an input-channel split), with dyadic weights (some
    zero) and a real input that makes the LIFs fire.
    """
    rng = np.random.default_rng(seed)
    b = GraphBuilder()
    x = b.input("x", TensorMeta((1, cin, size, size), "float32", "real", steps))
    r = b.input("r", TensorMeta((1, 4, size, size), "float32", "real", steps))
    b.param("w", dyadic(rng, 4, cin, 3, 3, scale=16))
    b.param("w1", dyadic(rng, 4, cin, 1, 1, scale=16))
    h = b.add("conv", Conv2d(weight="w", padding=(1, 1)), [b.add("lif0", LIF(), [x])])
    side = b.add("cut", Conv2d(weight="w1"), [b.add("lif_side", LIF(), [x])])
    h = b.add("add_real", Add(), [b.add("add", Add(), [h, side]), r])
    b.output("out", b.add("lif1", LIF(), [h]))
    return b.build()


def assert_integer_program_exact(graph: Graph, inputs: dict[str, torch.Tensor]) -> None:
    """Lower, place on loihi2 and quantize ``graph`` as compile does; then both backends must
    equal ``run_quantized`` bit for bit and agree on every count cell."""
    from sad_deploy.executor import BACKENDS, run
    from sad_deploy.hwprofile import load_profile
    from sad_deploy.partition import partition
    from sad_deploy.pipeline.lower import lower
    from sad_deploy.quantize import quantize_graph, run_quantized

    profile = load_profile("loihi2")
    lowered = lower(graph)
    placement = partition(lowered, profile)
    program = quantize_graph(lowered, profile, [inputs])
    assert not program.is_identity
    ref = run_quantized(program, inputs)
    results = [run(program, inputs, placement, backend=b) for b in BACKENDS]
    for backend, result in zip(BACKENDS, results, strict=True):
        for key, value in ref.outputs.items():
            assert torch.equal(result.outputs[key], value), (backend, key)
    dense, event = results
    assert dense.counts.cells == event.counts.cells
    assert len(dense.per_core) > 1 and dense.total.ac > 0 and dense.total.packets > 0
