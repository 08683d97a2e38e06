"""Write a compile's artifact directory, and re-render an artifact's report from report.json."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch

from sad_deploy import ir
from sad_deploy.pipeline import artifact as art
from sad_deploy.pipeline.compile import CompileOptions, CompileResult, Observer, compile_model
from sad_deploy.quantize import save_quantized
from sad_deploy.report import CompileReport, render_figures, render_html, render_markdown

DEFAULT_OUT = Path("build")


def write_reports(
    directory: Path, report: CompileReport, outputs: Mapping[str, torch.Tensor] | None
) -> dict[str, bytes]:
    """report.md, report.html and figures/*.png of ``report`` into ``directory``."""
    figures = render_figures(report, outputs)
    fig_dir = directory / "figures"
    fig_dir.mkdir(exist_ok=True)
    for key, png in figures.items():
        (fig_dir / f"{key}.png").write_bytes(png)
    (directory / art.REPORT_MD).write_text(render_markdown(report, figures))
    (directory / art.REPORT_HTML).write_text(render_html(report, figures))
    return figures


def _manifest(options: CompileOptions) -> dict[str, object]:
    return art.manifest_of(
        {
            "model": options.model,
            "weights": options.weights,
            "profile": options.profile,
            "fallback_profile": options.fallback_profile,
            "scene": options.scene,
            "seed": options.seed,
            "strategy": options.strategy,
            "backend": options.backend,
        }
    )


def write_artifact(result: CompileResult, options: CompileOptions, out: Path) -> Path:
    """Write every artifact file of ``result`` to ``out``, atomically (see `artifact`)."""

    def fill(d: Path) -> None:
        (d / art.MANIFEST).write_text(art.dump_json(_manifest(options)))
        (d / art.CONFIG).write_text(result.config_yaml)
        ir.save(result.graph, d / art.GRAPH_DIR)
        save_quantized(result.quantized, d / art.QUANTIZED_DIR)
        result.placement.save(d / art.PLACEMENT)
        art.write_outputs(result.outputs, d / art.OUTPUTS)
        (d / art.REPORT_JSON).write_text(result.report.to_json())
        (d / art.REPORT_SCHEMA).write_text(art.schema_json())
        write_reports(d, result.report, result.outputs)
        (d / art.TIMINGS).write_text(art.dump_json(dict(result.timings)))

    return art.write_atomically(out, fill)


def compile_to(
    options: CompileOptions, out: Path = DEFAULT_OUT, observer: Observer | None = None
) -> tuple[Path, CompileResult]:
    """`compile_model` then `write_artifact`; returns the artifact path and the result."""
    result = compile_model(options, observer)
    return write_artifact(result, options, out), result


def rerender(path: str | Path) -> Path:
    """Re-render report.md / report.html (and figures) of an artifact from its report.json."""
    a = art.open_artifact(path)
    report = a.report
    outputs = a.outputs() if (a.path / art.OUTPUTS).is_file() else None
    write_reports(a.path, report, outputs)
    return a.path
