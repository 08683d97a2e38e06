"""`compile_model`: model + profile + scene -> graph, placement, outputs and a `CompileReport`.

Stages, in order: load, trace, passes (value-preserving: the float graph stays bitwise the
torch model), lower (BN folded into the convs, as every chip needs), fit (the rate-free core
lower bound against the system, so a model far too large fails in seconds), calibrate (the
unfolded and the folded float graph run side by side on the scene: the spikes the fold flips,
firing rates for the partitioner, value ranges for the quantizer, the float reference of the
quantization report), partition, quantize, execute (the quantized graph: the profile's
integers on integer chips, float on float ones; its run is also the quantization report's),
estimate. These are three runs of the graph in all. A `SadDeployError` from any stage
propagates (the CLI prints it and exits 2).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path

import torch

from sad_deploy import __version__
from sad_deploy.data.synthetic import Sample
from sad_deploy.denormals import flushed_denormals
from sad_deploy.errors import SadDeployError
from sad_deploy.executor import RunResult, run
from sad_deploy.hwprofile import HardwareProfile, load_profile
from sad_deploy.ir import Graph
from sad_deploy.partition import Placement, check_fits, partition
from sad_deploy.passes import DEFAULT_PIPELINE, pass_name, run_passes
from sad_deploy.pipeline.estimate import Estimates, estimate_plan, layer_rows
from sad_deploy.pipeline.inputs import Calibration, CalibrationMeter, graph_inputs
from sad_deploy.pipeline.lower import lower, lowering_names, measure_fold
from sad_deploy.pipeline.model import (
    ModelSource,
    display_path,
    load_model,
    random_weights_warning,
    resolve_model,
    scene_for,
    sha256_of,
)
from sad_deploy.pipeline.sections import (
    graph_summary,
    lowering_section,
    placement_section,
    plan_section,
)
from sad_deploy.pipeline.stages import Advance, Observer, Silent, StageLog
from sad_deploy.quant.diagnostics import (
    FloatReference,
    QuantizedOutcome,
    report_from,
    report_neurons,
)
from sad_deploy.quantize import QuantizedGraph, QuantReport, quantize_graph
from sad_deploy.report.model import (
    CompileReport,
    LoweringSection,
    ModelInfo,
    ProfileInfo,
    QuantizationSection,
    SceneInfo,
)
from sad_deploy.sad import SAD
from sad_deploy.tracing import example_inputs, trace

DEFAULT_PROFILE = "loihi2"
OUTPUTS_FILE = "outputs.safetensors"


@dataclass(frozen=True, slots=True)
class CompileOptions:
    """What to compile, for which chip, on which scene."""

    model: str | Path | None = None
    weights: str | Path | None = None
    profile: str | Path = DEFAULT_PROFILE
    scene: str | Path | None = None
    seed: int | None = None
    strategy: str = "optimized"
    backend: str = "dense"
    fallback_profile: str | Path | None = None
    chips: int | None = None
    """Chips the system may use (default: the profile's ``chips`` or ``system.max_chips``)."""
    multiplex_batch: bool = False
    """Run a layer's images one after another on the same cores (``partition``)."""


@dataclass(frozen=True, slots=True)
class CompileResult:
    """Everything a compile produced; `report` is what gets written as report.json."""

    report: CompileReport
    graph: Graph
    placement: Placement
    outputs: Mapping[str, torch.Tensor]
    config_yaml: str
    profile: HardwareProfile
    timings: Mapping[str, float]
    quantized: QuantizedGraph


def _layer_errors(rep: QuantReport) -> dict[str, float]:
    """Node -> weight relative error (synapses) or spike mismatch fraction (neurons)."""
    out: dict[str, float] = {}
    for layer in rep.layers:
        value = (
            layer.weight_rel_error if layer.weight_rel_error is not None else layer.spike_mismatch
        )
        if value is not None:
            out[layer.node] = float(value)
    return out


def _quant_summary(rep: QuantReport, qgraph: QuantizedGraph) -> dict[str, float | int | str]:
    summary: dict[str, float | int | str] = {
        "numerics": type(qgraph.numerics).__name__,
        "core layers": len(qgraph.specs),
        "min spike agreement": float(rep.min_spike_agreement),
        "current overflows": sum(int(x.current_overflows) for x in rep.layers),
        "voltage overflows": sum(int(x.voltage_overflows) for x in rep.layers),
        "saturations": sum(int(x.saturations) for x in rep.layers),
    }
    if rep.segmentation_iou is not None:
        summary["segmentation IoU vs float"] = float(rep.segmentation_iou)
    if rep.trajectory_l2_m is not None:
        summary["trajectory L2 vs float [m]"] = float(rep.trajectory_l2_m)
    notes = "; ".join(rep.notes)
    if notes:
        summary["notes"] = notes
    return summary


def _quant_section(
    qgraph: QuantizedGraph, graph: Graph, ref: FloatReference, got: QuantizedOutcome
) -> QuantizationSection:
    """The report's quantization section: the executed (quantized) run against the float one."""
    rep = report_from(qgraph, graph, ref, got)
    return QuantizationSection(
        status="ok",
        reason=None,
        summary=_quant_summary(rep, qgraph),
        layer_errors=_layer_errors(rep),
    )


def execute_stage(
    graph: Graph | QuantizedGraph,
    inputs: Mapping[str, torch.Tensor],
    placement: Placement,
    profile: HardwareProfile,
    backend: str,
    log: StageLog,
    ref: FloatReference | None = None,
    advance: Advance | None = None,
) -> tuple[RunResult, QuantizedOutcome]:
    """Run the executor on the placed (quantized) graph, comparing its neurons with ``ref``."""
    mismatches: dict[str, float] = {}

    def observe(name: str, value: torch.Tensor) -> None:
        if ref is not None:
            mismatches[name] = ref.mismatch(name, value)

    present = {n.name for n in (graph.graph if isinstance(graph, QuantizedGraph) else graph)}
    watch = () if ref is None else ref.neurons & present
    result = run(graph, inputs, placement=placement, backend=backend, profile=profile,  # type: ignore[arg-type]
                 observe=observe, watch=watch, progress=advance)  # fmt: skip
    kind = "integer" if isinstance(graph, QuantizedGraph) and not graph.is_identity else "float"
    steps = result.counts.n_steps
    log.record("execute", "ok", f"{backend} backend, {kind} numerics: {steps} global time steps")
    got = QuantizedOutcome(result.outputs, mismatches, result.saturations, result.overflows)
    return result, got


def _bev_bounds(model: SAD) -> list[list[float]]:
    lift = model.cfg.lift
    return [[float(v) for v in lift.x_bound], [float(v) for v in lift.y_bound]]


def _model_info(model: SAD, source: ModelSource) -> ModelInfo:
    return ModelInfo(
        name=model.cfg.name,
        config=display_path(source.config),
        weights=None if source.weights is None else display_path(source.weights),
        weights_sha256=None if source.weights is None else sha256_of(source.weights),
        trained=source.weights is not None,
        parameters=sum(p.numel() for p in model.parameters()),
    )


def _profile_info(profile: HardwareProfile) -> ProfileInfo:
    origin = profile.origin
    return ProfileInfo(
        name=profile.name,
        description=profile.description,
        sha256=sha256_of(origin) if origin is not None and origin.is_file() else None,
    )


@dataclass(frozen=True, slots=True)
class _Loaded:
    source: ModelSource
    model: SAD
    profile: HardwareProfile
    fallback: HardwareProfile | None
    sample: Sample
    scene: SceneInfo
    warnings: tuple[str, ...]


def _load(options: CompileOptions) -> _Loaded:
    source = resolve_model(options.model, options.weights)
    model = load_model(source)
    profile = load_profile(options.profile)
    fallback = None if options.fallback_profile is None else load_profile(options.fallback_profile)
    sample, where, sha = scene_for(model.cfg, source, options.scene, options.seed)
    warnings = [] if source.weights is not None else [random_weights_warning(source)]
    if sha is None and options.seed is None:
        warnings.append(f"the scene is {where}")
    scene = SceneInfo(source=where, sha256=sha, command=str(sample.get("command", "")))
    return _Loaded(source, model, profile, fallback, sample, scene, tuple(warnings))


# Decaying membranes reach denormal floats, ~100x slower on CPU; flushing them changes no spike
# (the trainer and the evaluator do the same).
@flushed_denormals()
def compile_model(options: CompileOptions, observer: Observer | None = None) -> CompileResult:
    """Run every stage on ``options``; see the module docstring.

    Raises:
        SadDeployError: a bad model, weights, profile or scene; a model that does not fit the
            profile (PartitionError).
    """
    log = StageLog(observer or Silent())
    with log.stage("load", "loading model, profile and scene"):
        ld = _load(options)
    cfg = ld.model.cfg
    with log.stage("trace", "tracing the model into the IR"):
        traced = trace(ld.model, example_inputs(cfg))
    log.record("trace", "ok", f"{len(traced.nodes)} nodes")
    with log.stage("passes", "running graph passes"):
        passed = run_passes(traced)
    log.record("passes", "ok", ", ".join(pass_name(p) for p in DEFAULT_PIPELINE))
    graph, inputs, lowering, calib, ref = _lower(passed, ld, options, log)
    with log.stage("partition", f"partitioning onto {ld.profile.name}"):
        placement = partition(
            graph,
            ld.profile,
            rates=dict(calib.firing_rates),
            strategy=options.strategy,
            chips=options.chips,
            multiplex_batch=options.multiplex_batch,
        )
    log.record("partition", "ok", f"{placement.cores_used} cores on {placement.chips_used} chips")
    with log.stage("quantize", f"quantizing for {ld.profile.name}"):
        quantized = quantize_graph(graph, ld.profile, calib.ranges)
    kind = type(quantized.numerics).__name__
    log.record("quantize", "ok", f"{len(quantized.specs)} core nodes in {kind}")
    with log.stage("execute", f"running the executor ({options.backend})") as advance:
        result, got = execute_stage(
            quantized, inputs, placement, ld.profile, options.backend, log, ref, advance
        )
    quant = _quant_section(quantized, graph, ref, got)
    with log.stage("estimate", "energy and latency"):
        est = estimate_plan(
            graph,
            calib,
            result,
            placement,
            ld.profile,
            fallback=ld.fallback,
        )
    for err in est.errors:
        log.record("estimate", "error", err)
    ld = replace(ld, warnings=ld.warnings + est.warnings)
    return _finish(
        options, ld, traced, graph, lowering, calib, quantized, quant, placement, result, est, log
    )


class _Counter:
    """A NodeObserver that reports nodes seen as progress."""

    def __init__(self, total: int, advance: Advance) -> None:
        self.done, self.total, self.advance = 0, total, advance

    def see(self, node: object, ins: object, out: object) -> None:
        self.done += 1
        self.advance(self.done, self.total)


def _lower(
    passed: Graph, ld: _Loaded, options: CompileOptions, log: StageLog
) -> tuple[Graph, dict[str, torch.Tensor], LoweringSection, Calibration, FloatReference]:
    """The lowered graph, its inputs from the scene, the lowering's measured effect, and
    what the lowered (deployed float) graph's run measured: calibration and float reference.

    A model that cannot fit fails before any run (``check_fits``). The two float runs of the
    fold comparison are the compile's only interpreter runs: the calibration and the
    quantization report's float reference ride along the folded one.
    """
    with log.stage("lower", "folding BatchNorm into the convs"):
        graph = lower(passed)
        inputs = graph_inputs(graph, ld.sample, ld.model.cfg)
    with log.stage("fit", f"core lower bound on {ld.profile.name}"):
        bound = check_fits(
            graph, ld.profile, chips=options.chips, multiplex_batch=options.multiplex_batch
        )
    log.record("fit", "ok", f"at least {bound:,} cores")
    with log.stage("calibrate", "float runs on the scene (unfolded, folded)") as advance:
        meter = CalibrationMeter(graph, inputs)
        ref = FloatReference(graph, report_neurons(graph))
        total = len(graph.nodes)
        nodes = _Counter(total, advance)
        effect = measure_fold(passed, graph, inputs, (meter.see, ref.see, nodes.see))
        calib = meter.result()
    log.record("lower", "ok", f"{', '.join(lowering_names())}: {effect.summary()}")
    rates = len(calib.firing_rates)
    log.record("calibrate", "ok", f"firing rates of {rates} neuron nodes (the folded float run)")
    return graph, inputs, lowering_section(effect), calib, ref


def _finish(
    options: CompileOptions,
    ld: _Loaded,
    traced: Graph,
    graph: Graph,
    lowering: LoweringSection,
    calib: Calibration,
    quantized: QuantizedGraph,
    quant: QuantizationSection,
    placement: Placement,
    result: RunResult,
    est: Estimates,
    log: StageLog,
) -> CompileResult:
    counts, outputs = result.counts, result.outputs
    produced_by = f"executor ({options.backend})"
    warnings = list(ld.warnings)
    warnings += [f"{s.name}: {s.detail}" for s in log.stages if s.status != "ok"]
    report = CompileReport(
        tool_version=__version__,
        model=_model_info(ld.model, ld.source),
        profile=_profile_info(ld.profile),
        scene=ld.scene,
        warnings=warnings,
        stages=log.stages,
        graph=graph_summary(traced, graph, [pass_name(p) for p in DEFAULT_PIPELINE]),
        lowering=lowering,
        quantization=quant,
        placement=placement_section(placement, ld.profile, counts),
        energy=est.energy,
        latency=est.latency,
        layers=layer_rows(graph, calib, counts, est.node_energy_mj, quant.layer_errors, placement),
        plan=plan_section(outputs, ld.sample, produced_by, _bev_bounds(ld.model)),
        outputs_file=OUTPUTS_FILE,
    )
    return CompileResult(
        report=report,
        graph=graph,
        placement=placement,
        outputs=dict(outputs),
        config_yaml=ld.model.cfg.to_yaml(),
        profile=ld.profile,
        timings=dict(log.timings),
        quantized=quantized,
    )


__all__ = [
    "DEFAULT_PROFILE",
    "CompileOptions",
    "CompileResult",
    "Observer",
    "SadDeployError",
    "compile_model",
]
