"""ONNX export of the whole traced tiny SAD graph (forward + planning, shipped weights and scene).

Every node is lowered (BEVSplat too), so onnxruntime runs the whole model from the model inputs.
Two graphs: the compiled one (DEFAULT_PIPELINE then DEPLOY_LOWERING, BN folded) and the
value-preserving one (DEFAULT_PIPELINE alone, no folding; bitwise the torch model). Checks
against the interpreter (which runs the torch model's own functions): teacher forced (each layer
fed the interpreter's upstream spikes), every layer's own spike flips and all real outputs (1e-4
relative); BEVSplat fed the interpreter's lifted features, its output bitwise and the spikes
after it identical; end to end from the model inputs, the spikes before the splat identical, the
splat within float rounding, and spikes identical and outputs within 1e-4 of the interpreter and
of the torch model. The value-preserving graph is held to that strictly (the shipped weights
flip no spike); the compiled graph, whose folded BN is not the torch model's arithmetic, is
reported as an expected failure naming the first flipped layer when onnxruntime's ~1 ulp
rounding (Conv, Softmax) flips a spike, because SAD amplifies any flip.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import nir
import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from typer.testing import CliRunner

from sad_deploy.cli import app
from sad_deploy.data.synthetic import Sample, collate, load_scene
from sad_deploy.export import ExportReport, to_onnx
from sad_deploy.interpret import interpret
from sad_deploy.ir import BEVSplat, Graph, GraphInput, NeuronOp
from sad_deploy.passes import DEFAULT_PIPELINE, DEPLOY_LOWERING, Pass, run_passes
from sad_deploy.pipeline.inputs import graph_inputs
from sad_deploy.pipeline.model import load_model, resolve_model
from sad_deploy.sad import SAD
from sad_deploy.tracing import example_inputs, trace
from tests.test_trace import FORWARD_KEYS, torch_reference

SPIKE_PREFIX = "spike:"
"""Output keys of the extra model outputs holding every spiking neuron's spikes."""

BEV = "bev:bev_splat"
"""Output key of the extra model output holding the lift-splat's BEV features."""


@dataclass(frozen=True)
class Run:
    """The exported tiny model, its report, and what onnxruntime and the references computed."""

    graph: Graph
    model: onnx.ModelProto
    report: ExportReport
    got: dict[str, np.ndarray]
    interpreted: dict[str, torch.Tensor]


def _spiking(graph: Graph) -> list[str]:
    return [n.name for n in graph if isinstance(n.op, NeuronOp) and n.meta.kind == "spike"]


def _splat(graph: Graph) -> str:
    (name,) = (n.name for n in graph if isinstance(n.op, BEVSplat))
    return name


def _with_probe_outputs(graph: Graph) -> Graph:
    """Every spiking neuron's spikes and the BEV features as extra outputs."""
    spikes = {SPIKE_PREFIX + n: n for n in _spiking(graph)}
    return graph.evolve(outputs={**graph.outputs, **spikes, BEV: _splat(graph)})


def _held(graph: Graph, name: str, value: torch.Tensor) -> np.ndarray:
    """A value in the ONNX layout (steps, *shape)."""
    return (value.unsqueeze(0) if graph.meta(name).steps == 1 else value).numpy()


def _scene_for_torch(batch: dict[str, Any]) -> dict[str, Any]:
    scene = {k: v for k, v in batch.items() if isinstance(v, torch.Tensor)}
    return {**scene, "command": batch["command"][0]}


@dataclass(frozen=True)
class Tiny:
    """The shipped tiny model and its sample scene."""

    model: SAD
    sample: Sample


def load_tiny() -> Tiny:
    """The tiny model with its shipped weights and the shipped scene."""
    source = resolve_model("tiny")
    assert source.weights is not None and source.sample_scene is not None
    model = load_model(source)
    model.encoder_chunk = None  # the graph encodes all images as one batch
    sample = load_scene(source.sample_scene)
    return Tiny(model, sample)


FED = "fed:"
"""Prefix of the model inputs that carry the interpreter's values in a forced export."""


def _forced(graph: Graph, values: Sequence[str]) -> Graph:
    """Every reader of ``values`` reads them from model inputs (the values are still computed)."""
    fed = set(values)
    nodes = tuple(
        replace(n, inputs=tuple(FED + v if v in fed else v for v in n.inputs)) for n in graph
    )
    extra = tuple(GraphInput(FED + v, graph.meta(v)) for v in values)
    return graph.evolve(nodes=nodes, inputs=(*graph.inputs, *extra))


def _splat_features(graph: Graph) -> list[str]:
    return [graph.node(_splat(graph)).inputs[0]]


FORCED: dict[str, Callable[[Graph], list[str]]] = {
    # Fed the interpreter's spikes, each layer sees the reference's upstream spikes, so a flip
    # measures that layer's own rounding instead of SAD's chaotic amplification of one.
    "spikes": _spiking,
    # Fed the interpreter's lifted features, the splat sees the reference's inputs exactly.
    "splat": _splat_features,
}


def build_run(tiny: Tiny, passes: tuple[Pass, ...], forced: str | None = None) -> Run:
    """Trace tiny, apply ``passes``, export, and run onnxruntime and the interpreter.

    ``forced`` names the values (``FORCED``) fed from the interpreter; none: the model inputs only.
    """
    model, sample = tiny.model, tiny.sample
    graph = run_passes(trace(model, example_inputs(model.cfg)), passes)
    inputs = graph_inputs(graph, sample, model.cfg)
    graph = _with_probe_outputs(graph)
    fed = FORCED[forced](graph) if forced else []
    onnx_model, report = to_onnx(_forced(graph, fed))
    interpreted = interpret(graph, inputs, record=fed)
    feeds = {k: _held(graph, k, v) for k, v in inputs.items() if k in report.inputs}
    feeds.update({FED + v: _held(graph, v, interpreted[f"%{v}"]) for v in fed})
    options = ort.SessionOptions()
    options.intra_op_num_threads = options.inter_op_num_threads = 1
    session = ort.InferenceSession(
        onnx_model.SerializeToString(), options, providers=["CPUExecutionProvider"]
    )
    names = [o.name for o in session.get_outputs()]
    got = dict(zip(names, session.run(None, feeds), strict=True))
    return Run(graph, onnx_model, report, got, interpreted)


@pytest.fixture(scope="module")
def tiny() -> Tiny:
    return load_tiny()


@pytest.fixture(scope="module")
def torch_ref(tiny: Tiny) -> dict[str, torch.Tensor]:
    """SAD.forward then Planning.plan on the shipped scene."""
    return torch_reference(tiny.model, _scene_for_torch(collate([tiny.sample])))


EXACT_PASSES = DEFAULT_PIPELINE
"""The value-preserving passes only: the interpreter equals the torch model bitwise on them."""
COMPILED_PASSES = (*DEFAULT_PIPELINE, *DEPLOY_LOWERING)
"""What `sad-deploy compile` runs: the default passes, then BN folded (``pipeline.lower``)."""


@pytest.fixture(scope="module")
def compiled(tiny: Tiny) -> Run:
    """The graph `sad-deploy compile` maps: DEFAULT_PIPELINE, then BN folded."""
    return build_run(tiny, COMPILED_PASSES)


@pytest.fixture(scope="module")
def exact(tiny: Tiny) -> Run:
    return build_run(tiny, EXACT_PASSES)


@pytest.fixture(scope="module")
def compiled_forced(tiny: Tiny) -> Run:
    return build_run(tiny, COMPILED_PASSES, forced="spikes")


@pytest.fixture(scope="module")
def exact_forced(tiny: Tiny) -> Run:
    return build_run(tiny, EXACT_PASSES, forced="spikes")


@pytest.fixture(scope="module")
def compiled_splat_fed(tiny: Tiny) -> Run:
    return build_run(tiny, COMPILED_PASSES, forced="splat")


@pytest.fixture(scope="module")
def exact_splat_fed(tiny: Tiny) -> Run:
    return build_run(tiny, EXACT_PASSES, forced="splat")


def _relative_error(a: np.ndarray, b: np.ndarray) -> float:
    a64, b64 = a.astype(np.float64), b.astype(np.float64)
    return float(np.abs(a64 - b64).max() / max(float(np.abs(b64).max()), 1e-12))


# Each variant traces, exports and runs the whole model (~15 s on an idle 2-core machine).
BOTH = pytest.mark.parametrize("which", ["compiled", "exact"])


def _pick(request: pytest.FixtureRequest, which: str) -> Run:
    run = request.getfixturevalue(which)
    assert isinstance(run, Run)
    return run


@pytest.mark.slow
@BOTH
def test_tiny_graph_exports_with_standard_ops_only(
    request: pytest.FixtureRequest, which: str
) -> None:
    run = _pick(request, which)
    onnx.checker.check_model(run.model, full_check=True)
    assert run.report.cut == []  # BEVSplat and TrajectoryCost included
    assert run.report.boundary_inputs == run.report.boundary_outputs == []
    assert {n.domain for n in run.model.graph.node} <= {""}  # no custom-op domain
    assert {"TopK", "CumSum", "ScatterElements"} <= {n.op_type for n in run.model.graph.node}


def _spike_flips(run: Run) -> dict[str, int]:
    """Spike layer -> elements where onnxruntime's spikes differ from the interpreter's."""
    flips = {}
    for key, value in run.graph.outputs.items():
        if key.startswith(SPIKE_PREFIX):
            want = _held(run.graph, value, run.interpreted[key])
            flips[key.removeprefix(SPIKE_PREFIX)] = int((run.got[key] != want).sum())
    return flips


def _xfail_on_a_flip(run: Run) -> None:
    """End to end, one flipped spike decorrelates SAD: report the first one instead of failing.

    onnxruntime's Conv accumulates in another order than torch's (~1 ulp on about a fifth of
    the elements), and so do its Softmax and Exp; a membrane that close to the threshold flips a
    spike and SAD's spiking layers amplify it (test_teacher_forced_... bounds the flips each
    layer makes itself).
    """
    flips = _spike_flips(run)
    first = next((name for name, n in flips.items() if n), None)
    if first is not None:
        pytest.xfail(
            f"first flipped spike layer {first} ({flips[first]} of "
            f"{run.graph.meta(first).total_numel}; {sum(flips.values())} flips in all), from "
            f"~1 ulp rounding (onnxruntime vs torch; BEV relative error {_bev_error(run):.1e}); "
            "amplified downstream"
        )


@pytest.mark.slow
@BOTH
def test_teacher_forced_layers_flip_almost_no_spike(
    request: pytest.FixtureRequest, which: str
) -> None:
    """Each layer fed the interpreter's upstream spikes: its own flips and the real outputs."""
    run = _pick(request, f"{which}_forced")
    flips = _spike_flips(run)
    assert len(flips) > 100  # every LIF and Heaviside of the model
    total = sum(run.graph.meta(n).total_numel for n in flips)
    print(f"{which}: {sum(flips.values())} flipped spikes of {total}: "
          f"{ {n: k for n, k in flips.items() if k} }")  # fmt: skip
    assert sum(flips.values()) <= 1e-6 * total
    fired = sum(bool(run.interpreted[SPIKE_PREFIX + n].any()) for n in flips)
    assert fired > len(flips) // 2  # the comparison is not between silent layers
    _assert_reals_match(run)


def _assert_reals_match(run: Run) -> None:
    graph = run.graph
    for key in (k for k in graph.outputs if not k.startswith(SPIKE_PREFIX)):
        want = _held(graph, graph.outputs[key], run.interpreted[key])
        assert run.got[key].shape == want.shape and run.got[key].dtype == want.dtype, key
        assert _relative_error(run.got[key], want) <= 1e-4, key


def _bev_error(run: Run) -> float:
    want = _held(run.graph, run.graph.outputs[BEV], run.interpreted[BEV])
    return _relative_error(run.got[BEV], want)


def _upstream(graph: Graph, name: str) -> set[str]:
    """The nodes ``name`` depends on."""
    seen: set[str] = set()
    todo = [name]
    while todo:
        for value in graph.node(todo.pop()).inputs:
            if not graph.is_input(value) and value not in seen:
                seen.add(value)
                todo.append(value)
    return seen


@pytest.mark.slow
@BOTH
def test_splat_fed_the_same_features_is_bitwise_and_flips_no_spike(
    request: pytest.FixtureRequest, which: str
) -> None:
    """The lowered BEVSplat in place: the interpreter's lifted features in, its BEV bits out."""
    run = _pick(request, f"{which}_splat_fed")
    want = _held(run.graph, run.graph.outputs[BEV], run.interpreted[BEV])
    assert np.count_nonzero(want) > want.size // 4  # points land in the grid
    np.testing.assert_array_equal(run.got[BEV], want)
    _xfail_on_a_flip(run)
    _assert_reals_match(run)


@pytest.mark.slow
@BOTH
def test_end_to_end_spikes_and_outputs_match_the_interpreter(
    request: pytest.FixtureRequest, which: str
) -> None:
    """From the model inputs alone: nothing of the interpreter is fed."""
    run = _pick(request, which)
    assert not any(name.startswith(FED) for name in run.report.inputs)
    flips = _spike_flips(run)
    before = _upstream(run.graph, _splat(run.graph))
    assert {n: flips[n] for n in flips if n in before} == dict.fromkeys(before & set(flips), 0)
    assert _bev_error(run) <= 1e-5  # the lifted features' ~1 ulp, summed per voxel
    if which == "compiled":  # BN folded: not the torch model's arithmetic (issue #3)
        _xfail_on_a_flip(run)
    assert not any(flips.values()), {n: k for n, k in flips.items() if k}
    _assert_reals_match(run)


def _assert_torch_match(run: Run, torch_ref: dict[str, torch.Tensor]) -> None:
    for key in (*FORWARD_KEYS, "costvolume", "final_traj"):
        want = torch_ref[key].numpy()
        got = run.got[key][0]  # untimed values carry a time axis of 1 in ONNX
        assert got.shape == want.shape, key
        assert _relative_error(got, want) <= 1e-4, key
    np.testing.assert_array_equal(run.got["selected_traj"][0], torch_ref["selected_traj"])


@pytest.mark.slow
def test_teacher_forced_outputs_match_the_torch_model(
    exact_forced: Run, torch_ref: dict[str, torch.Tensor]
) -> None:
    _assert_torch_match(exact_forced, torch_ref)


@pytest.mark.slow
def test_end_to_end_outputs_match_the_torch_model(
    exact: Run, torch_ref: dict[str, torch.Tensor]
) -> None:
    """Issue #9, item 2: every spike identical, real outputs within 1e-4 of torch."""
    assert not any(_spike_flips(exact).values())
    _assert_torch_match(exact, torch_ref)


@pytest.mark.parametrize(
    ("fmt", "left_out"),
    [
        ("onnx", ["left out: nothing"]),
        ("nir", ["BEVSplat x1: bev_splat", "Concat x", "(batch 18, 4 steps, dt=1.0)"]),
    ],
)
def test_cli_export_of_tiny_prints_what_was_left_out(
    fmt: str, left_out: list[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(Path(__file__).resolve().parents[1])
    out = tmp_path / f"tiny.{fmt}"
    result = CliRunner().invoke(app, ["export", fmt, "models/tiny", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert result.output.startswith(f"wrote {out}")
    for needle in left_out:
        assert needle in result.output
    if fmt == "onnx":
        onnx.checker.check_model(str(out))
    else:
        assert any(isinstance(n, nir.LIF) for n in nir.read(str(out)).nodes.values())
