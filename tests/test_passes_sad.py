"""Differential test of the passes on the traced SAD graph (tiny): outputs stay the model's.

The traced graph's interpreter is the torch model bitwise, and every pass of
``DEFAULT_PIPELINE`` is value-preserving: after each, every output and every spiking layer is
bitwise what it was before. BN folding is not among them: it is the deployment lowering
(``pipeline.lower``), which changes the float arithmetic (about 1e-7 relative per folded
layer); SAD amplifies such differences chaotically (see official_ref_visible/README: 1 ulp of
weight noise decorrelates the decoder), so the lowering is measured: its per-layer flipped
spikes are counted (``measure_fold``, checked here against recorded interpreter runs) and
printed. No fold can do better: the fold is computed in float64 and rounded once, and moving
every conv weight by one ulp without folding flips as many spikes
(``test_one_ulp_of_weight_noise_flips_as_many_spikes``).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sad_deploy.denormals import flushed_denormals
from sad_deploy.interpret import compare_outputs, interpret
from sad_deploy.ir import Conv2d, Graph, NeuronOp
from sad_deploy.ir.builder import rewrite
from sad_deploy.ir.tensor import to_numpy
from sad_deploy.passes import DEFAULT_PIPELINE, fold_batchnorm, pass_name, run_passes
from sad_deploy.pipeline.compile import CompileOptions, _load
from sad_deploy.pipeline.inputs import graph_inputs as pipeline_inputs
from sad_deploy.pipeline.lower import lower, measure_fold
from sad_deploy.sad import SAD
from sad_deploy.tracing import example_inputs, trace
from tests.test_trace import assert_matches, graph_inputs, scene, tiny, torch_reference

pytestmark = pytest.mark.slow
__all__ = ["tiny"]  # the module fixture, shared with test_trace


def _spike_layers(graph: Graph) -> list[str]:
    return [n.name for n in graph if isinstance(n.op, NeuronOp) and n.meta.kind == "spike"]


def _shared(before: Graph, after: Graph) -> list[str]:
    """Spiking layers of ``before`` that ``after`` has with the same meta (comparable)."""
    return [
        n for n in _spike_layers(before) if (m := after.get(n)) and m.meta == before.node(n).meta
    ]


def test_every_default_pass_keeps_every_spike_and_output_bitwise(tiny: SAD) -> None:
    s = scene(tiny)
    inputs = graph_inputs(tiny, s)
    ref = torch_reference(tiny, s)
    graph = trace(tiny, inputs)
    layers = _spike_layers(graph)
    base = interpret(graph, inputs, record=layers)
    assert_matches(base, ref)
    for key, value in ref.items():  # the traced graph is the torch model, bit for bit
        assert torch.equal(base[key], value), key
    for p in DEFAULT_PIPELINE:
        after = run_passes(graph, (p,))
        kept = _shared(graph, after)
        assert len(kept) == len(layers), (pass_name(p), sorted(set(layers) - set(kept)))
        got = interpret(after, inputs, record=kept)
        report = compare_outputs(base, got, graph)
        assert not report.only_in_one and report.identical, f"{pass_name(p)}:\n{report.format()}"
        graph, base = after, got


def test_fold_batchnorm_flips_are_counted_per_layer(tiny: SAD) -> None:
    inputs = graph_inputs(tiny, scene(tiny))
    graph = run_passes(trace(tiny, inputs))
    lowered = lower(graph)
    effect = measure_fold(graph, lowered, inputs)
    print(f"\n{effect.format()}")
    # The streamed count is the count of two recorded runs, layer by layer.
    layers = _spike_layers(graph)
    report = compare_outputs(
        interpret(graph, inputs, record=layers), interpret(lowered, inputs, record=layers), graph
    )
    assert [x.node for x in effect.layers] == layers
    for x in effect.layers:
        d = report[f"%{x.node}"]
        assert (x.flipped, x.spikes) == (d.flips, d.numel), x.node
    assert effect.output_rel_error == report.max_rel_error  # the recorded layers are spikes
    assert effect.batchnorms_folded > 0
    worst = effect.worst
    assert worst is not None
    assert worst.fraction == max(report[f"%{n}"].flip_fraction for n in layers)
    if worst.fraction > 1e-4:
        pytest.xfail(
            f"BN folding's ~1e-7 float changes are amplified chaotically by SAD's spiking "
            f"layers beyond 1e-4 flipped spikes: {worst.node} {worst.fraction:.2e} "
            "(per-layer table printed above)"
        )


def _ulp_noise(graph: Graph, seed: int = 0) -> Graph:
    """Every Conv2d weight moved by -1, 0 or +1 ulp (float32), element by element."""
    rng = np.random.default_rng(seed)
    params = {}
    for node in graph:
        if isinstance(node.op, Conv2d):
            w = to_numpy(graph.param(node.op.weight)).astype(np.float32)
            step = rng.integers(-1, 2, w.shape)
            moved = np.nextafter(w, np.where(step > 0, np.inf, -np.inf).astype(np.float32))
            params[node.op.weight] = torch.from_numpy(np.where(step == 0, w, moved))
    return rewrite(graph, params=params)


def test_one_ulp_of_weight_noise_flips_as_many_spikes(tiny: SAD) -> None:
    inputs = graph_inputs(tiny, scene(tiny))
    graph = trace(tiny, inputs)
    layers = _spike_layers(graph)
    base = interpret(graph, inputs, record=layers)

    def flips(changed: Graph) -> tuple[float, float]:
        report = compare_outputs(base, interpret(changed, inputs, record=layers), graph)
        rows = [report[f"%{n}"] for n in layers]
        return report.max_flip_fraction, sum(d.flips for d in rows) / sum(d.numel for d in rows)

    noise, fold = flips(_ulp_noise(graph)), flips(run_passes(graph, (fold_batchnorm,)))
    print(f"max / total flipped: 1-ulp weight noise {noise[0]:.2e} / {noise[1]:.2e}, "
          f"fold_batchnorm {fold[0]:.2e} / {fold[1]:.2e}")  # fmt: skip
    assert noise[0] > 1e-4  # the network itself breaks the 1e-4 bound at one ulp
    assert fold[1] <= 10 * noise[1]  # and folding flips no more than that noise, in order


@flushed_denormals()
def test_fold_batchnorm_on_the_trained_tiny_model_flips_under_1e4_per_layer() -> None:
    # The random-weight model above is chaotic; the trained default model and its sample scene
    # are the case the 1e-4 per-layer criterion is about (issue #3, item 5, tiny config).
    ld = _load(CompileOptions(model="tiny"))
    graph = run_passes(trace(ld.model, example_inputs(ld.model.cfg)))
    inputs = pipeline_inputs(graph, ld.sample, ld.model.cfg)
    effect = measure_fold(graph, lower(graph), inputs)
    print(f"\n{effect.format()}")
    assert effect.batchnorms_folded > 0 and effect.worst is not None
    assert all(x.fraction <= 1e-4 for x in effect.layers), effect.worst
    assert effect.output_rel_error <= 1e-4, effect.worst_output
    assert effect.plan_l2_m is not None and effect.plan_l2_m <= 1e-4
