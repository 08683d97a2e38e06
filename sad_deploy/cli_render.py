"""What the CLI prints: stage progress, a plan with its energy and latency, per-layer tables."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from contextlib import AbstractContextManager, contextmanager
from pathlib import Path
from types import MappingProxyType

from rich.console import Console
from rich.progress import BarColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn
from rich.table import Table

from sad_deploy.errors import ExportError
from sad_deploy.ir import Graph, SynapseOp
from sad_deploy.pipeline.layers import dense_flops, layer_nodes
from sad_deploy.pipeline.stages import Advance
from sad_deploy.report.document import num
from sad_deploy.report.model import CompileReport, EnergySection, LatencySection, PlanSection


class _RichStages:
    """Shows each stage as a spinner line that ends with its wall time; stages that report
    progress (graph runs: nodes done of all) get a bar too."""

    def __init__(self, progress: Progress) -> None:
        self.progress = progress

    @contextmanager
    def _span(self, description: str) -> Iterator[Advance]:
        task = self.progress.add_task(description, total=None)

        def advance(done: int, total: int) -> None:
            self.progress.update(task, completed=done, total=total)

        yield advance
        self.progress.update(task, completed=1, total=1)

    def stage(self, name: str, description: str) -> AbstractContextManager[Advance]:
        return self._span(f"{name}: {description}")


@contextmanager
def progress_observer(console: Console) -> Iterator[_RichStages]:
    """A pipeline observer that draws rich progress on ``console``."""
    columns = (SpinnerColumn(finished_text="done"), TextColumn("{task.description}"), BarColumn(12))
    with Progress(*columns, TimeElapsedColumn(), console=console, transient=False) as progress:
        yield _RichStages(progress)


def print_run(
    console: Console, plan: PlanSection, energy: EnergySection, latency: LatencySection
) -> None:
    """The plan, the four energy accountings and the latency, one line each."""
    if plan.status == "ok":
        end = [round(v, 3) for v in plan.final_traj[-1][:2]] if plan.final_traj else None
        console.print(
            f"plan ({plan.produced_by}): command {plan.command}, candidate "
            f"{plan.selected_index}/{plan.candidates}, refined end point {end} m"
        )
    else:
        console.print(f"plan: {plan.status}: {plan.reason}")
    for a in energy.accountings:
        bound = ">= " if a.lower_bound else ""
        value = (
            f"{bound}{num(a.total_mj)} mJ" if a.total_mj is not None else f"{a.status} ({a.reason})"
        )
        console.print(f"energy [{a.method}]: {value}", markup=False)
    if latency.total_s is not None:
        bound = ">= " if latency.excluded else ""
        console.print(
            f"latency: {bound}{num(latency.total_s)} s per plan, "
            f"critical core {latency.critical_core}"
        )
    else:
        console.print(f"latency: {latency.status} ({latency.reason})", markup=False)


def print_layers(console: Console, graph: Graph, report: CompileReport | None) -> None:
    """A per-layer table; with a report, its measured columns too."""
    rows = {r.name: r for r in report.layers} if report is not None else {}
    table = Table("node", "op", "input", "steps", "FLOPs", "rate", "ACs", "MACs", "share")
    for node in layer_nodes(graph):
        r = rows.get(node.name)
        flops = dense_flops(graph, node) if isinstance(node.op, SynapseOp) else 0
        rate = None if r is None else (r.firing_rate if r.firing_rate is not None else r.input_rate)
        share = None if r is None or r.energy_share is None else f"{100 * r.energy_share:.2f} %"
        table.add_row(
            node.name,
            node.op.type_name,
            graph.meta(node.inputs[0]).kind,
            str(node.meta.steps),
            num(flops),
            num(rate, 3),
            num(None if r is None else r.ac),
            num(None if r is None else r.mac_dense),
            share or "n/a",
        )
    console.print(table)


def _onnx(graph: Graph, out: Path) -> str:
    from sad_deploy.export import export_onnx

    return export_onnx(graph, out).summary()


def _nir(graph: Graph, out: Path) -> str:
    from sad_deploy.export import export_nir

    return export_nir(graph, out)[1].summary()


EXPORT_FORMATS: Mapping[str, Callable[[Graph, Path], str]] = MappingProxyType(
    {"onnx": _onnx, "nir": _nir}
)
"""Export format -> writer returning a summary line."""


def export_graph(fmt: str, target: str | None, out: Path) -> str:
    """Export the graph of an artifact or model; returns a summary line."""
    from sad_deploy.pipeline import graph_of

    writer = EXPORT_FORMATS.get(fmt)
    if writer is None:
        raise ExportError(f"unknown export format {fmt!r}; use one of {sorted(EXPORT_FORMATS)}")
    graph, _ = graph_of(target)
    out.parent.mkdir(parents=True, exist_ok=True)
    return writer(graph, out)
