"""The report as a list of blocks (headings, text, tables, figures), shared by the renderers.

Markdown and HTML render the same blocks, so the two never disagree on a number.
"""

from __future__ import annotations

from dataclasses import dataclass

from sad_deploy.report.model import CompileReport, LayerRow

MAX_LAYER_ROWS = 400


@dataclass(frozen=True, slots=True)
class Heading:
    """A section heading."""

    level: int
    text: str


@dataclass(frozen=True, slots=True)
class Para:
    """A paragraph; ``loud`` paragraphs are warnings."""

    text: str
    loud: bool = False


@dataclass(frozen=True, slots=True)
class Table:
    """A table of strings."""

    headers: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]


@dataclass(frozen=True, slots=True)
class Figure:
    """A figure by key (see `plots.FIGURES`)."""

    key: str
    caption: str


Block = Heading | Para | Table | Figure


def num(value: float | int | None, digits: int = 4) -> str:
    """A number for a table: n/a for None, ints with separators, floats to ``digits``."""
    if value is None:
        return "n/a"
    if isinstance(value, int):
        return f"{value:,}"
    return f"{value:.{digits}g}"


def _pct(value: float | None) -> str:
    return "n/a" if value is None else f"{100 * value:.2f} %"


def _header(r: CompileReport) -> list[Block]:
    m = r.model
    blocks: list[Block] = [Heading(1, f"sad-deploy report: {m.name} on {r.profile.name}")]
    blocks += [Para(f"WARNING: {w}", loud=True) for w in r.warnings]
    weights = m.weights or "none (random initialisation)"
    blocks.append(
        Table(
            ("item", "value"),
            (
                ("model config", m.config),
                ("weights", weights),
                ("parameters", num(m.parameters)),
                ("profile", f"{r.profile.name}: {r.profile.description or ''}"),
                ("scene", f"{r.scene.source} (command {r.scene.command})"),
                ("sad_deploy", r.tool_version),
            ),
        )
    )
    rows = tuple((s.name, s.status, s.detail) for s in r.stages)
    return [*blocks, Heading(2, "Stages"), Table(("stage", "status", "detail"), rows)]


def _energy(r: CompileReport) -> list[Block]:
    rows = tuple(
        (
            a.title,
            (">= " if a.lower_bound else "") + num(a.total_mj),
            ", ".join(f"{k} {num(v)}" for k, v in a.terms_mj.items()) or (a.reason or ""),
        )
        for a in r.energy.accountings
    )
    blocks: list[Block] = [
        Heading(2, "Energy per plan"),
        Table(("accounting", "mJ per plan", "breakdown [mJ] / reason"), rows),
    ]
    if r.energy.values_used:
        vals = tuple(
            (
                v.path,
                num(v.value),
                v.kind or "",
                v.src or "",
                num(v.count),
                "yes" if v.flagged else "",
            )
            for v in r.energy.values_used
        )
        blocks += [
            Para("Profile values used (flagged: our estimate, derived, or a fallback):"),
            Table(("field", "value", "kind", "source", "count", "flagged"), vals),
        ]
    blocks += [Para(f"Excluded from the profile total: {e}") for e in r.energy.excluded]
    return [*blocks, Figure("energy", "Energy per plan: the four accountings")]


def _latency(r: CompileReport) -> list[Block]:
    lat = r.latency
    if lat.total_s is None:
        return [Heading(2, "Latency per plan"), Para(f"Latency: {lat.status}: {lat.reason}")]
    parts = ", ".join(f"{k} {num(v)} s" for k, v in lat.breakdown_s.items())
    where = f"chip {lat.critical_core_chip}, mesh {lat.critical_core_xyz}"
    bound = ">= " if lat.excluded else ""
    steps = f"({lat.mode}; {len(lat.per_step_s)} steps)"
    return [
        Heading(2, "Latency per plan"),
        Para(f"{bound}{num(lat.total_s)} s per plan {steps}: {parts}."),
        *[Para(f"Not timed (unknown in the profile): {e}") for e in lat.excluded],
        Para(f"Critical core: {lat.critical_core} ({where})."),
        *[Para(f"Note: {n}") for n in lat.notes],
        Figure("latency", "Length of each global time step"),
    ]


def _measured(counts: dict[str, int]) -> list[Block]:
    if not counts:
        return []
    rows = tuple((k, num(v)) for k, v in counts.items())
    return [
        Para(
            "Traffic the executor counted over the plan (packets include the partial sums "
            "of layers split by input channel, sent only when a part delivered events):"
        ),
        Table(("quantity", "per plan"), rows),
    ]


def _placement(r: CompileReport) -> list[Block]:
    p = r.placement
    traffic = tuple((k, num(v)) for k, v in p.traffic.items())
    return [
        Heading(2, "Cores and chips"),
        Table(
            ("item", "value"),
            (
                ("cores used", num(p.cores_used)),
                ("core lower bound", num(p.core_lower_bound)),
                ("chips used", num(p.chips_used)),
                ("cores per chip", num(p.cores_per_chip)),
                ("chip mesh", " x ".join(str(v) for v in p.chip_shape)),
                ("host groups", ", ".join(p.host_groups) or "none"),
                ("host nodes", num(p.host_nodes)),
                ("strategy", p.strategy or ""),
            ),
        ),
        Para("Expected traffic per time step (partitioner, calibrated firing rates):"),
        Table(("quantity", "per step"), traffic),
        *_measured(p.measured_traffic),
        *[Para(f"Note: {n}") for n in p.notes],
        Figure("mesh", "Used cores on the mesh: neurons per core and packets sent"),
    ]


def _layer_row(row: LayerRow) -> tuple[str, ...]:
    rate = row.firing_rate if row.firing_rate is not None else row.input_rate
    return (
        row.name,
        row.op,
        row.input_kind,
        num(row.flops),
        num(rate, 3),
        num(row.ac),
        num(row.mac_dense),
        _pct(row.energy_share),
        num(row.quant_error, 3),
        "host" if row.on_host else "cores",
    )


def _layers(r: CompileReport) -> list[Block]:
    shown = r.layers[:MAX_LAYER_ROWS]
    head = (
        "node",
        "op",
        "input",
        "FLOPs",
        "rate",
        "ACs",
        "MACs",
        "energy share",
        "quant. error",
        "on",
    )
    blocks: list[Block] = [
        Heading(2, "Per layer"),
        Para(
            "rate: firing rate of a neuron's output, or the non-zero fraction of a synapse "
            "op's input (calibration run); FLOPs: dense multiply-accumulates per plan."
        ),
        Table(head, tuple(_layer_row(row) for row in shown)),
    ]
    if len(r.layers) > len(shown):
        blocks.append(Para(f"... {len(r.layers) - len(shown)} more rows in report.json"))
    return [*blocks, Figure("firing", "Firing rate of every spiking neuron node")]


def _plan(r: CompileReport) -> list[Block]:
    p = r.plan
    blocks: list[Block] = [Heading(2, "Plan")]
    if p.status != "ok":
        return [*blocks, Para(f"Plan: {p.status}: {p.reason}")]
    final = p.final_traj[-1] if p.final_traj else None
    blocks.append(
        Para(
            f"Produced by the {p.produced_by}. Command {p.command}; candidate "
            f"{p.selected_index} of {p.candidates} chosen; refined end point "
            f"{final and [round(v, 3) for v in final[:2]]} m; L2 to the expert's end point "
            f"{num(p.l2_final_m)} m."
        )
    )
    return [*blocks, Figure("bev", "BEV outputs with the expert, chosen and refined plans")]


def _quantization(r: CompileReport) -> list[Block]:
    q = r.quantization
    if q.status != "ok":
        return [Heading(2, "Quantization"), Para(f"Quantization: {q.status}: {q.reason}")]
    rows = tuple((k, str(v)) for k, v in q.summary.items())
    return [Heading(2, "Quantization"), Table(("item", "value"), rows)]


def _lowering(r: CompileReport) -> list[Block]:
    low = r.lowering
    if low is None:
        return [Para("Lowering: not measured (a report from before it was).")]
    worst = (
        f"worst layer {low.worst_layer} ({low.worst_layer_fraction:.2e})"
        if low.worst_layer is not None
        else "no layer flips"
    )
    plan = "n/a" if low.plan_l2_m is None else f"{low.plan_l2_m:.3g} m"
    out = "" if low.worst_output is None else f" ({low.worst_output})"
    flipped = tuple(x for x in low.layers if x.flipped)
    blocks: list[Block] = [
        Para(
            f"Lowering ({', '.join(low.passes)}): {low.batchnorms_folded} BatchNorms folded into "
            f"the convs. Against the unfolded float graph on the scene, end to end: "
            f"{num(low.flipped)} of {num(low.spikes)} spikes flipped ({low.flip_fraction:.2e}); "
            f"{len(flipped)} of {len(low.layers)} spiking layers flip, {worst}; real outputs up "
            f"to {low.output_rel_error:.2e} relative{out}; plan moved {plan}."
        )
    ]
    if flipped:
        rows = tuple(
            (x.node, num(x.spikes), num(x.flipped), f"{x.flipped / x.spikes:.2e}")
            for x in flipped[:MAX_LAYER_ROWS]
        )
        blocks.append(Table(("layer", "spikes", "flipped by the fold", "fraction"), rows))
    if len(flipped) > MAX_LAYER_ROWS:
        blocks.append(Para(f"... {len(flipped) - MAX_LAYER_ROWS} more layers in report.json"))
    return blocks


def build_document(report: CompileReport) -> list[Block]:
    """Every block of the report, in reading order."""
    g = report.graph
    graph = Para(
        f"IR: {g.nodes_traced} nodes traced, {g.nodes} deployed after the value-preserving "
        f"passes ({', '.join(g.passes)}) and the lowering; {num(g.param_values)} parameter "
        "values."
    )
    return [
        *_header(report),
        Heading(2, "Graph"),
        graph,
        *_lowering(report),
        *_energy(report),
        *_latency(report),
        *_placement(report),
        *_quantization(report),
        *_plan(report),
        *_layers(report),
    ]
