"""Energy and latency of one plan, the four accountings side by side, and per-layer rows."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from sad_deploy import energy, latency
from sad_deploy.counts import CountTable
from sad_deploy.errors import ProfileError
from sad_deploy.executor import RunResult
from sad_deploy.hwprofile import HardwareProfile
from sad_deploy.ir import Graph, NeuronOp, SynapseOp
from sad_deploy.partition import Placement
from sad_deploy.partition.place import chip_mesh_shape
from sad_deploy.pipeline.inputs import Calibration
from sad_deploy.pipeline.layers import dense_flops, layer_nodes, paper_records, total_flops
from sad_deploy.pipeline.sections import (
    chip_use,
    failed_accounting,
    failed_latency,
    latency_section,
    literature,
    profile_accounting,
    values_used,
)
from sad_deploy.report.model import EnergySection, LatencySection, LayerRow


@dataclass(frozen=True, slots=True)
class Estimates:
    """Energy and latency sections plus per-node dynamic energy (mJ)."""

    energy: EnergySection
    latency: LatencySection
    node_energy_mj: Mapping[str, float]
    errors: tuple[str, ...]
    warnings: tuple[str, ...] = ()
    """Figures that are lower bounds because profile values are unknown."""


def _latency(
    run: RunResult, placement: Placement, profile: HardwareProfile, fallback: HardwareProfile | None
) -> tuple[LatencySection, float | None, str | None]:
    """The latency section; events of unknown duration make it a stated lower bound."""
    try:
        rep = latency.estimate_run(
            run,
            chip_use(placement, profile),
            profile,
            host_flops=run.counts.total.host_flops,
            fallback=fallback,
            unknown="exclude",
        )
    except ProfileError as err:
        return failed_latency(str(err)), None, f"latency: {err}"
    return latency_section(rep, placement), rep.total_s, None


def _node_energy(
    counts: CountTable, profile: HardwareProfile, fallback: HardwareProfile | None
) -> dict[str, float]:
    out = {}
    for node, c in counts.by_node.items():
        out[node] = energy.estimate(c, profile, fallback=fallback, unknown="exclude").total_mj
    return out


def estimate_plan(
    graph: Graph,
    calib: Calibration,
    run: RunResult,
    placement: Placement,
    profile: HardwareProfile,
    *,
    fallback: HardwareProfile | None = None,
) -> Estimates:
    """All four energy accountings and the latency of one executed plan.

    The paper formula and the ANN counterpart need only the graph and the calibration run; the
    profile and exact 45 nm accountings and the latency use the executor's counts. Unknown
    profile values make the profile figures stated lower bounds (`Estimates.warnings`).
    """
    accountings = [
        literature(
            "paper_formula",
            energy.paper_formula_from_layers(paper_records(graph, calib.input_rates)),
        ),
        literature("ann_counterpart", energy.ann_counterpart(total_flops(graph))),
    ]
    if placement.chips_used > profile.chips:  # the mapping grew a single-chip profile
        profile = profile.scaled_to(
            placement.chips_used, chip_mesh_shape(profile, placement.chips_used)
        )
    lat, lat_s, lat_err = _latency(run, placement, profile, fallback)
    errors = [lat_err] if lat_err else []
    warnings = [f"latency is a lower bound: {'; '.join(lat.excluded)}"] if lat.excluded else []
    exact = literature("exact_45nm", energy.exact_45nm(run.counts.total))
    try:
        est = energy.estimate(
            run.counts.total,
            profile,
            latency_s=lat_s,
            chips_used=placement.chips_used,
            cores_used=placement.cores_used,
            # One barrier ends each global step on a barrier-synchronised chip.
            barriers=run.counts.n_steps if profile.timestep.mode == "barrier" else 0,
            fallback=fallback,
            unknown="exclude",
        )
        prof = profile_accounting(est)
        node_mj = _node_energy(run.counts, profile, fallback)
        used, excluded, site = values_used(est.fields_used), list(est.excluded), est.mac_site
        if est.unknown:
            warnings.append(f"profile energy is a lower bound: {'; '.join(est.unknown)}")
    except ProfileError as err:
        prof, node_mj, used, excluded, site = (
            failed_accounting("profile", str(err)),
            {},
            [],
            [],
            None,
        )
        errors.append(f"energy: {err}")
    section = EnergySection(
        accountings=[prof, exact, *accountings], values_used=used, excluded=excluded, mac_site=site
    )
    return Estimates(section, lat, node_mj, tuple(errors), tuple(warnings))


def layer_rows(
    graph: Graph,
    calib: Calibration,
    counts: CountTable,
    node_energy_mj: Mapping[str, float],
    quant_errors: Mapping[str, float],
    placement: Placement,
) -> list[LayerRow]:
    """One row per synapse and neuron node (see `LayerRow`)."""
    dynamic = math.fsum(node_energy_mj.values())
    host = set(placement.host_nodes) | {
        n for n, g in placement.node_group.items() if g in set(placement.host_groups)
    }
    rows = []
    for node in layer_nodes(graph):
        c = counts.by_node.get(node.name)
        e = node_energy_mj.get(node.name)
        is_syn = isinstance(node.op, SynapseOp)
        rows.append(
            LayerRow(
                name=node.name,
                op=node.op.type_name,
                input_kind=graph.meta(node.inputs[0]).kind,
                steps=node.meta.steps,
                shape=list(node.meta.shape),
                flops=dense_flops(graph, node) if is_syn else 0,
                input_rate=calib.input_rates.get(node.name),
                firing_rate=calib.firing_rates.get(node.name)
                if isinstance(node.op, NeuronOp)
                else None,
                ac=None if c is None else c.ac,
                mac_dense=None if c is None else c.mac_dense,
                mac_effective=None if c is None else c.mac_effective,
                energy_mj=e,
                energy_share=None if e is None or dynamic <= 0 else e / dynamic,
                quant_error=quant_errors.get(node.name),
                on_host=node.name in host,
                source=node.source,
            )
        )
    return rows
