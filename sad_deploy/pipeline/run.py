"""Run a compiled artifact on a scene, and get the graph of an artifact or a model."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sad_deploy.data.synthetic import Sample, load_scene
from sad_deploy.hwprofile import load_profile
from sad_deploy.ir import Graph
from sad_deploy.passes import run_passes
from sad_deploy.pipeline.artifact import CONFIG, open_artifact
from sad_deploy.pipeline.compile import execute_stage
from sad_deploy.pipeline.estimate import estimate_plan
from sad_deploy.pipeline.inputs import calibrate, graph_inputs
from sad_deploy.pipeline.lower import lower
from sad_deploy.pipeline.model import load_model, resolve_model, synthetic_scene
from sad_deploy.pipeline.sections import plan_section
from sad_deploy.pipeline.stages import Silent, StageLog
from sad_deploy.report.model import CompileReport, EnergySection, LatencySection, PlanSection
from sad_deploy.sad import SADConfig
from sad_deploy.tracing import example_inputs, trace


@dataclass(frozen=True, slots=True)
class RunSummary:
    """One plan of an artifact on a scene: the plan, its energy and its latency."""

    scene: str
    plan: PlanSection
    energy: EnergySection
    latency: LatencySection
    stages: tuple[str, ...]


def _scene(
    report: CompileReport, cfg: SADConfig, scene: str | Path | None, seed: int | None
) -> tuple[Sample, str]:
    if seed is not None:
        return synthetic_scene(cfg, seed), f"synthetic seed {seed}"
    if scene is not None:
        return load_scene(scene), str(scene)
    if report.scene.sha256 is not None and Path(report.scene.source).is_file():
        return load_scene(report.scene.source), report.scene.source
    return synthetic_scene(cfg, 0), "synthetic seed 0"


def run_artifact(
    path: str | Path,
    scene: str | Path | None = None,
    seed: int | None = None,
    backend: str | None = None,
) -> RunSummary:
    """Run the artifact's graph on a scene (default: the scene it was compiled with)."""
    a = open_artifact(path)
    report = a.report
    cfg = SADConfig.load(a.path / CONFIG)
    graph, placement, quantized = a.graph(), a.placement(), a.quantized()
    profile = load_profile(str(a.manifest.get("profile") or report.profile.name))
    sample, where = _scene(report, cfg, scene, seed)
    inputs = graph_inputs(graph, sample, cfg)
    calib = calibrate(graph, inputs)
    chosen = backend or str(a.manifest.get("backend") or "dense")
    log = StageLog(observer=Silent())
    run, _ = execute_stage(quantized, inputs, placement, profile, chosen, log)
    fallback = a.manifest.get("fallback_profile")
    est = estimate_plan(
        graph,
        calib,
        run,
        placement,
        profile,
        fallback=None if fallback is None else load_profile(str(fallback)),
    )
    plan = plan_section(run.outputs, sample, f"executor ({chosen})", report.plan.bev_bounds)
    notes = tuple(f"{s.name}: {s.status}: {s.detail}" for s in log.stages)
    notes += est.errors + est.warnings
    return RunSummary(where, plan, est.energy, est.latency, notes)


def graph_of(spec: str | Path | None) -> tuple[Graph, CompileReport | None]:
    """The compiled graph of an artifact (with its report), or a model traced, passed, lowered."""
    if spec is not None and (Path(spec) / "artifact.json").is_file():
        a = open_artifact(spec)
        return a.graph(), a.report
    model = load_model(resolve_model(spec))
    return lower(run_passes(trace(model, example_inputs(model.cfg)))), None
