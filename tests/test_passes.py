"""Graph passes: differential tests against the interpreter, refusals, and properties."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from sad_deploy.errors import GraphError, PassError
from sad_deploy.interpret import OutputComparison, compare_outputs, interpret
from sad_deploy.ir import (
    LIF,
    Add,
    Affine,
    BatchNorm,
    Constant,
    Conv2d,
    Graph,
    GraphBuilder,
    Linear,
    MeanT,
    Mul,
    Node,
    RepeatT,
    TensorMeta,
)
from sad_deploy.ir.examples import conv_bn_lif_graph, every_op_graph
from sad_deploy.passes import (
    DEFAULT_PIPELINE,
    DEPLOY_LOWERING,
    Pass,
    dedupe_repeat,
    eliminate_dead_code,
    fold_batchnorm,
    fold_constants,
    pass_name,
    run_passes,
)
from tests.test_interpret import random_inputs

F32 = "float32"


def _bn(
    b: GraphBuilder, rng: np.random.Generator, name: str, c: int, affine: bool = True
) -> BatchNorm:
    b.param(f"{name}.mean", rng.normal(0, 0.3, c).astype(np.float32))
    b.param(f"{name}.var", rng.uniform(0.2, 2.0, c).astype(np.float32))
    if affine:
        b.param(f"{name}.w", rng.normal(1, 0.3, c).astype(np.float32))
        b.param(f"{name}.b", rng.normal(0, 0.3, c).astype(np.float32))
    return BatchNorm(
        running_mean=f"{name}.mean",
        running_var=f"{name}.var",
        weight=f"{name}.w" if affine else None,
        bias=f"{name}.b" if affine else None,
    )


def _conv(
    b: GraphBuilder, rng: np.random.Generator, name: str, cin: int, cout: int, **kw: Any
) -> Conv2d:
    b.param(
        f"{name}.weight",
        rng.normal(0, 0.4, (cout, cin // kw.get("groups", 1), 3, 3)).astype(np.float32),
    )
    return Conv2d(weight=f"{name}.weight", padding=(1, 1), **kw)


def common_spikes(before: Graph, after: Graph) -> list[str]:
    """Spike values present in both graphs with the same meta (comparable per layer)."""
    return [
        n.name
        for n in before
        if n.meta.kind == "spike"
        and after.get(n.name) is not None
        and after.node(n.name).meta == n.meta
    ]


def differential(before: Graph, after: Graph, inputs: dict[str, torch.Tensor]) -> OutputComparison:
    """Outputs and every shared spike layer of the two graphs, compared."""
    layers = common_spikes(before, after)
    a = interpret(before, inputs, record=layers)
    b = interpret(after, inputs, record=layers)
    return compare_outputs(a, b, before)


@pytest.mark.parametrize(
    "make", [every_op_graph, conv_bn_lif_graph], ids=["every_op", "conv_bn_lif"]
)
@pytest.mark.parametrize("p", DEFAULT_PIPELINE, ids=pass_name)
def test_each_default_pass_preserves_outputs(make: Callable[[], Graph], p: Pass) -> None:
    graph = make()
    inputs = random_inputs(graph, seed=11, scale=2.0)
    after = run_passes(graph, [p])
    report = differential(graph, after, inputs)
    assert not report.only_in_one
    assert report.identical, report.format()  # value-preserving: every spike, every bit


def test_full_pipeline_on_every_op_graph() -> None:
    graph = every_op_graph()
    after = run_passes(graph)
    assert after.node("conv1").meta.steps == 1 and after.node("conv1").inputs == ("image",)
    report = differential(graph, after, random_inputs(graph, seed=12, scale=2.0))
    assert report.identical and not report.only_in_one, report.format()
    assert set(after.params) == {p for n in after for p in n.op.param_names()}
    assert any(isinstance(n.op, BatchNorm) for n in after)  # folding is the lowering's job
    lowered = run_passes(after, DEPLOY_LOWERING)
    assert not any(isinstance(n.op, BatchNorm) for n in lowered)
    assert set(lowered.params) == {p for n in lowered for p in n.op.param_names()}


@pytest.mark.parametrize(
    "make", [every_op_graph, conv_bn_lif_graph], ids=["every_op", "conv_bn_lif"]
)
def test_fold_batchnorm_flips_few_spikes(make: Callable[[], Graph]) -> None:
    graph = make()
    after = run_passes(graph, [fold_batchnorm])
    report = differential(graph, after, random_inputs(graph, seed=11, scale=2.0))
    assert not report.only_in_one
    # Folding rounds differently: report flips per spike layer, bound them.
    print(f"\n{make.__name__} after fold_batchnorm:\n{report.format()}")
    assert report.max_flip_fraction <= 0.05
    assert report.max_rel_error < 1e-3


# fold_batchnorm ----------------------------------------------------------------------------


def _shared_conv_graph(output_conv: bool) -> Graph:
    rng = np.random.default_rng(0)
    b = GraphBuilder()
    x = b.input("x", TensorMeta((1, 2, 5, 5), F32, "real"))
    c = b.add("conv", _conv(b, rng, "conv", 2, 2), [x])
    bn = b.add("bn", _bn(b, rng, "bn", 2), [c])
    b.output("y", bn)
    if output_conv:
        b.output("raw", c)
    else:
        b.output("z", b.add("other", Affine(scale=2.0), [c]))
    return b.build()


@pytest.mark.parametrize("output_conv", [False, True], ids=["second_reader", "graph_output"])
def test_fold_batchnorm_refuses_shared_producer(output_conv: bool) -> None:
    graph = _shared_conv_graph(output_conv)
    assert fold_batchnorm(graph) == graph
    with pytest.raises(PassError, match=r"%bn.*%conv"):
        fold_batchnorm(graph, strict=True)


def test_fold_batchnorm_leaves_bn_after_add_and_rank3_linear() -> None:
    rng = np.random.default_rng(1)
    b = GraphBuilder()
    x = b.input("x", TensorMeta((1, 2, 4, 4), F32, "real"))
    s = b.add("sum", Add(), [x, x])
    b.output("a", b.add("bn_add", _bn(b, rng, "bn_add", 2), [s]))
    seq = b.input("seq", TensorMeta((2, 3, 4), F32, "real"))
    b.param("lin.weight", rng.normal(0, 1, (3, 4)).astype(np.float32))
    lin = b.add("lin", Linear(weight="lin.weight"), [seq])  # (2, 3, 3): BN axis 1 != features
    b.output("c", b.add("bn_lin", _bn(b, rng, "bn_lin", 3), [lin]))
    graph = b.build()
    assert fold_batchnorm(graph, strict=True) == graph


def test_fold_batchnorm_linear_rank2_and_bn_chain() -> None:
    rng = np.random.default_rng(2)
    b = GraphBuilder()
    x = b.input("x", TensorMeta((5, 4), F32, "real"))
    b.param("fc.weight", rng.normal(0, 1, (3, 4)).astype(np.float32))
    b.param("fc.bias", rng.normal(0, 1, 3).astype(np.float32))
    h = b.add("fc", Linear(weight="fc.weight", bias="fc.bias"), [x])
    h = b.add("bn1", _bn(b, rng, "bn1", 3, affine=False), [h])
    b.output("y", b.add("bn2", _bn(b, rng, "bn2", 3), [h]))
    graph = b.build()
    folded = run_passes(graph, [fold_batchnorm])
    assert [type(n.op) for n in folded] == [Linear]
    (fc,) = folded.nodes
    assert fc.name == "fc" and set(folded.params) == set(fc.op.param_names())
    ins = random_inputs(graph, seed=3)
    assert (
        compare_outputs(interpret(graph, ins), interpret(folded, ins), graph).max_rel_error < 1e-6
    )


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    cin=st.integers(1, 4),
    cout=st.integers(1, 4),
    stride=st.integers(1, 2),
    bias=st.booleans(),
    affine=st.booleans(),
    steps=st.integers(1, 3),
)
def test_fold_batchnorm_property(
    seed: int, cin: int, cout: int, stride: int, bias: bool, affine: bool, steps: int
) -> None:
    """BN folding preserves a random conv+BN graph's output within 1e-5 relative."""
    rng = np.random.default_rng(seed)
    b = GraphBuilder()
    x = b.input("x", TensorMeta((2, cin, 6, 5), F32, "real", steps))
    conv = _conv(b, rng, "conv", cin, cout, stride=(stride, stride))
    if bias:
        b.param("conv.bias", rng.normal(0, 1, cout).astype(np.float32))
        conv = Conv2d(
            weight=conv.weight, bias="conv.bias", stride=conv.stride, padding=conv.padding
        )
    h = b.add("conv", conv, [x])
    b.output("y", b.add("bn", _bn(b, rng, "bn", cout, affine), [h]))
    graph = b.build()
    folded = run_passes(graph, [fold_batchnorm])
    assert not any(isinstance(n.op, BatchNorm) for n in folded)
    ins = random_inputs(graph, seed=seed % 1000)
    report = compare_outputs(interpret(graph, ins), interpret(folded, ins), graph)
    assert report.max_rel_error <= 1e-5


# fold_constants and eliminate_dead_code ----------------------------------------------------


def _constant_graph() -> Graph:
    b = GraphBuilder()
    x = b.input("x", TensorMeta((2, 3), F32, "real"))
    b.param("c", np.arange(6, dtype=np.float32).reshape(2, 3) / 7)
    b.param("k", np.full((2, 3), 0.3, np.float32))
    c = b.add("c", Constant(value="c"), [])
    k = b.add("k", Constant(value="k"), [])
    scaled = b.add("scaled", Affine(scale=3.0, offset=-1.0), [c])
    prod = b.add("prod", Mul(), [scaled, k])
    b.output("y", b.add("y", Add(), [x, prod]))
    b.output("rep", b.add("rep", RepeatT(steps=3), [prod]))  # steps 3: stays a run-time op
    return b.build()


def test_fold_constants_evaluates_constant_subgraphs() -> None:
    graph = _constant_graph()
    folded = run_passes(graph, [fold_constants])
    kinds = {n.name: type(n.op) for n in folded}
    assert kinds["scaled"] is Constant and kinds["prod"] is Constant
    assert kinds["rep"] is RepeatT and kinds["y"] is Add
    ins = random_inputs(graph, seed=4)
    assert compare_outputs(interpret(graph, ins), interpret(folded, ins), graph).identical
    cleaned = run_passes(folded, [eliminate_dead_code])
    assert [n.name for n in cleaned] == ["prod", "y", "rep"]
    assert set(cleaned.params) == {"prod.value"}


def test_fold_constants_size_limit() -> None:
    graph = _constant_graph()
    assert fold_constants(graph, max_elements=5) == graph


def test_eliminate_dead_code_drops_unread_nodes_and_params() -> None:
    rng = np.random.default_rng(5)
    b = GraphBuilder()
    x = b.input("x", TensorMeta((1, 2, 4, 4), F32, "real"))
    b.add("dead", _conv(b, rng, "dead", 2, 2), [x])
    b.output("y", b.add("live", Affine(scale=2.0), [x]))
    graph = b.build()
    cleaned = eliminate_dead_code(graph)
    assert [n.name for n in cleaned] == ["live"] and not cleaned.params
    assert cleaned.inputs == graph.inputs


# dedupe_repeat ----------------------------------------------------------------------------


def conv_work(graph: Graph) -> int:
    """Multiply-accumulates of every Conv2d over all its time steps."""
    total = 0
    for n in graph:
        if isinstance(n.op, Conv2d):
            w = graph.params[n.op.weight].shape
            total += n.meta.steps * math.prod(n.meta.shape) * math.prod(w[1:])
    return total


def _encoder_stem(steps: int) -> Graph:
    rng = np.random.default_rng(6)
    b = GraphBuilder()
    img = b.input("img", TensorMeta((2, 3, 8, 8), F32, "real"))
    rep = b.add("rep", RepeatT(steps=steps), [img])
    h = b.add("conv1", _conv(b, rng, "conv1", 3, 4), [rep])
    h = b.add("bn1", _bn(b, rng, "bn1", 4), [h])
    s = b.add("lif1", LIF(), [h])
    h = b.add("conv2", _conv(b, rng, "conv2", 4, 4), [s])
    b.output("rate", b.add("mean", MeanT(), [h]))
    return b.build()


def test_dedupe_repeat_runs_first_conv_once_bitwise() -> None:
    steps = 4
    graph = _encoder_stem(steps)
    after = run_passes(graph, [dedupe_repeat])
    conv1 = after.node("conv1")
    assert conv1.inputs == ("img",) and conv1.meta.steps == 1
    assert after.node("bn1").meta.steps == 1
    assert isinstance(after.node(after.node("lif1").inputs[0]).op, RepeatT)
    assert "rep" not in after  # the orphaned RepeatT is gone
    per_step = conv_work(graph.evolve(nodes=(graph.node("conv1"),))) // steps
    assert conv_work(after) == conv_work(graph) - (steps - 1) * per_step
    ins = random_inputs(graph, seed=7, scale=3.0)
    report = differential(graph, after, ins)
    assert report.identical and "%lif1" in {d.key for d in report.diffs}


def test_dedupe_repeat_moves_multi_input_ops_and_leaves_spikes() -> None:
    b = GraphBuilder()
    x = b.input("x", TensorMeta((1, 4), F32, "real"))
    s = b.input("s", TensorMeta((1, 4), F32, "spike"))
    ra, rb = b.add("ra", RepeatT(steps=3), [x]), b.add("rb", RepeatT(steps=3), [x])
    b.output("sum", b.add("sum", Add(), [ra, rb]))
    rs = b.add("rs", RepeatT(steps=3), [s])
    b.output("neg", b.add("neg", Affine(scale=-1.0, offset=1.0), [rs]))
    graph = b.build()
    after = run_passes(graph, [dedupe_repeat])
    assert after.node("sum").inputs == ("x", "x") and after.output_keys("sum.repeat") == ("sum",)
    assert after.node("neg").inputs == ("rs",)
    ins = {"x": torch.randn(1, 4), "s": torch.tensor([[0.0, 1.0, 1.0, 0.0]])}
    assert compare_outputs(interpret(graph, ins), interpret(after, ins), graph).identical


# run_passes -------------------------------------------------------------------------------


def test_run_passes_names_the_pass_in_errors() -> None:
    graph = conv_bn_lif_graph()

    def break_graph(g: Graph) -> Graph:
        bad = g.nodes[0]
        return g.evolve(nodes=(Node(bad.name, bad.op, ("nowhere",), bad.meta), *g.nodes[1:]))

    def refuse(g: Graph) -> Graph:
        raise PassError("precondition does not hold")

    def crash(g: Graph) -> Graph:
        raise ZeroDivisionError("bug")

    with pytest.raises(PassError, match="pass break_graph produced an invalid graph"):
        run_passes(graph, [eliminate_dead_code, break_graph])
    with pytest.raises(PassError, match="pass refuse: precondition"):
        run_passes(graph, [refuse])
    with pytest.raises(ZeroDivisionError) as err:
        run_passes(graph, [crash])
    assert "raised in graph pass crash" in err.value.__notes__
    with pytest.raises(GraphError, match="input graph is invalid"):
        run_passes(break_graph(graph))
