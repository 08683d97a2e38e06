"""Report sections built from stage results (pure functions; no stage runs here)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from sad_deploy.counts import CountTable
from sad_deploy.energy import EnergyReport, FieldUse, LiteratureEnergy
from sad_deploy.hwprofile import HardwareProfile
from sad_deploy.ir import Graph
from sad_deploy.latency import LatencyReport
from sad_deploy.partition import Placement
from sad_deploy.pipeline.lower import FoldEffect, lowering_names
from sad_deploy.report.model import (
    Accounting,
    CoreTable,
    GraphSummary,
    LatencySection,
    LayerFlipRow,
    LoweringSection,
    PlacementSection,
    PlanSection,
    ProfileValue,
)

ACCOUNTING_TITLES = {
    "profile": "hardware profile (synop, neuron, routing, host, static)",
    "exact_45nm": "exact per-tensor counts at 45 nm",
    "paper_formula": "SAD paper formula (E_MAC x first layer + E_AC x SOPs)",
    "ann_counterpart": "ANN counterpart (E_MAC x all FLOPs)",
}


def graph_summary(traced: Graph, graph: Graph, passes: Sequence[str]) -> GraphSummary:
    """Sizes of the graph before and after the passes."""
    hist = Counter(n.op.type_name for n in graph.nodes)
    return GraphSummary(
        nodes_traced=len(traced.nodes),
        nodes=len(graph.nodes),
        passes=list(passes),
        params=len(graph.params),
        param_values=sum(int(np.prod(p.shape)) for p in graph.params.values()),
        op_histogram=dict(sorted(hist.items())),
        inputs={i.name: list(i.meta.shape) for i in graph.inputs},
        outputs=list(graph.outputs),
    )


def lowering_section(effect: FoldEffect) -> LoweringSection:
    """The report's record of the lowering's measured effect."""
    worst = effect.worst
    return LoweringSection(
        passes=lowering_names(),
        batchnorms_folded=effect.batchnorms_folded,
        spikes=effect.spikes,
        flipped=effect.flipped,
        flip_fraction=effect.fraction,
        worst_layer=None if worst is None else worst.node,
        worst_layer_fraction=0.0 if worst is None else worst.fraction,
        output_rel_error=effect.output_rel_error,
        worst_output=effect.worst_output,
        plan_l2_m=effect.plan_l2_m,
        layers=[
            LayerFlipRow(node=x.node, spikes=x.spikes, flipped=x.flipped) for x in effect.layers
        ],
    )


def values_used(uses: Iterable[FieldUse]) -> list[ProfileValue]:
    """Report rows for the profile values an estimate used."""
    return [
        ProfileValue(
            path=u.path,
            value=u.value,
            kind=u.kind,
            src=f"fallback {u.fallback}: {u.src}" if u.fallback else u.src,
            count=u.count,
            term=u.term,
            flagged=u.flagged,
        )
        for u in uses
    ]


def literature(method: str, result: LiteratureEnergy) -> Accounting:
    """An accounting row from a 45 nm literature figure."""
    return Accounting(
        method=method,
        title=ACCOUNTING_TITLES[method],
        status="ok",
        reason=None,
        total_mj=result.total_mj,
        terms_mj=dict(result.terms_mj),
        ops=dict(result.ops),
        source=result.constants.source,
    )


def profile_accounting(est: EnergyReport) -> Accounting:
    """The profile accounting row of an `energy.estimate` result."""
    return Accounting(
        method="profile",
        title=ACCOUNTING_TITLES["profile"],
        status="ok",
        reason=None,
        total_mj=est.total_mj,
        lower_bound=bool(est.excluded),
        terms_mj=dict(est.breakdown_mj),
        ops={},
        source=f"profile {est.profile} (the values used are listed below)",
    )


def failed_accounting(method: str, reason: str) -> Accounting:
    """An accounting row that could not be computed (the reason says why)."""
    return Accounting(
        method=method,
        title=ACCOUNTING_TITLES[method],
        status="error",
        reason=reason,
        total_mj=None,
        terms_mj={},
        ops={},
        source="",
    )


def latency_section(report: LatencyReport, placement: Placement) -> LatencySection:
    """The latency section of a run that has counts."""
    chip = xyz = None
    if report.critical_core is not None:
        try:
            c, _, pos = placement.positions.of(report.critical_core)
            chip, xyz = c, list(pos)
        except KeyError:
            pass
    return LatencySection(
        status="ok",
        reason=None,
        total_s=report.total_s,
        excluded=list(report.excluded),
        mode=report.mode,
        breakdown_s=dict(report.breakdown_s),
        per_step_s=list(report.per_step_s),
        critical_core=report.critical_core,
        critical_core_chip=chip,
        critical_core_xyz=xyz,
        tiles_used=report.tiles_used,
        values_used=values_used(report.fields_used),
        notes=list(report.notes),
    )


def failed_latency(reason: str) -> LatencySection:
    """The latency section when the latency model refused (the reason says why)."""
    return LatencySection(
        status="error",
        reason=reason,
        total_s=None,
        mode=None,
        breakdown_s={},
        per_step_s=[],
        critical_core=None,
        critical_core_chip=None,
        critical_core_xyz=None,
        tiles_used=None,
        values_used=[],
        notes=[],
    )


@dataclass(frozen=True, slots=True)
class ChipUse:
    """What the latency model needs of a placement (`latency.ChipUse`)."""

    tiles_used: int
    chips_used: int


def chip_use(placement: Placement, profile: HardwareProfile) -> ChipUse:
    """Largest number of tiles used on one chip, and the chips used."""
    pos = placement.positions
    tile = pos.local if profile.is_unconstrained else pos.local // profile.chip.cores_per_tile
    span = int(tile.max(initial=0)) + 1
    pairs = np.unique(pos.chip.astype(np.int64) * span + tile)
    most = int(np.bincount(pairs // span).max(initial=1)) if len(pairs) else 1
    return ChipUse(tiles_used=max(most, 1), chips_used=max(placement.chips_used, 1))


def _core_loads(placement: Placement, cores: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Neurons and neuron-group slices on each of the (sorted) used ``cores``."""
    held = [t.cores for t in placement.slices]
    if not held:
        return np.zeros(len(cores), np.int64), np.zeros(len(cores), np.int64)
    core = np.concatenate(held)
    size = np.concatenate([t.tile_sizes() for t in placement.slices])
    at = np.minimum(np.searchsorted(cores, core), max(len(cores) - 1, 0))
    mine = cores[at] == core if len(cores) else np.zeros(len(core), bool)
    neurons = np.bincount(at[mine], weights=size[mine], minlength=len(cores))
    return np.rint(neurons).astype(np.int64), np.bincount(at[mine], minlength=len(cores))


def core_table(placement: Placement, profile: HardwareProfile, counts: CountTable) -> CoreTable:
    """Columns per used core: chip, tile, neurons, slices and the executor's traffic."""
    pos = placement.positions
    neurons, slices = _core_loads(placement, pos.core)
    tile_x, tile_y = profile.tiles_xy(pos.local)
    traffic = counts.core_fields(pos.core, ("packets", "ac", "mac_effective"))
    return CoreTable(
        core=pos.core.tolist(),
        chip=pos.chip.tolist(),
        tile_x=tile_x.tolist(),
        tile_y=tile_y.tolist(),
        neurons=neurons.tolist(),
        slices=slices.tolist(),
        packets=traffic["packets"].tolist(),
        synaptic_events=(traffic["ac"] + traffic["mac_effective"]).tolist(),
    )


#: Executor count fields shown as the measured traffic of a plan.
MEASURED_TRAFFIC = (
    "spikes",
    "packets",
    "partial_sum_packets",
    "intra_tile_packets",
    "hops_ew",
    "hops_ns",
    "chip_crossings",
    "host_bytes_in",
    "host_bytes_out",
)


def placement_section(
    placement: Placement, profile: HardwareProfile, counts: CountTable
) -> PlacementSection:
    """Cores, chips, host groups and traffic of a placement."""
    t = placement.traffic
    traffic = {
        "packets": t.packets,
        "intra_core_pairs": t.intra_core_pairs,
        "spike_hops": t.spike_hops,
        "chip_crossings": t.chip_crossings,
        "core_to_host_spikes": t.core_to_host_spikes,
        "host_to_core_values": t.host_to_core_values,
    }
    return PlacementSection(
        status="ok",
        reason=None,
        strategy=placement.strategy,
        cores_used=placement.cores_used,
        chips_used=placement.chips_used,
        core_lower_bound=placement.core_lower_bound,
        cores_per_chip=placement.cores_per_chip,
        chip_shape=list(placement.chip_shape),
        host_groups=list(placement.host_groups),
        host_nodes=len(placement.host_nodes),
        traffic=traffic,
        measured_traffic={f: getattr(counts.total, f) for f in MEASURED_TRAFFIC},
        cores=core_table(placement, profile, counts),
        notes=list(placement.notes) + ([] if t.exact else ["hop sums sampled, not exact"]),
    )


def _rows(x: torch.Tensor) -> list[list[float]]:
    return [[float(v) for v in row] for row in x.detach().double().reshape(-1, 3).tolist()]


def plan_section(
    outputs: Mapping[str, torch.Tensor],
    sample: Mapping[str, object],
    produced_by: str,
    bev_bounds: list[list[float]],
) -> PlanSection:
    """The chosen and refined trajectories, with the expert's for comparison."""
    command = str(sample.get("command", ""))
    gt = sample.get("gt_trajectory")
    gt_rows = _rows(gt[1:]) if isinstance(gt, torch.Tensor) else []
    if "final_traj" not in outputs:
        return PlanSection(
            status="not available",
            reason="the graph has no planning outputs (planning disabled in the config)",
            produced_by=produced_by,
            command=command,
            candidates=0,
            selected_index=None,
            selected_traj=[],
            final_traj=[],
            gt_traj=gt_rows,
            l2_final_m=None,
            bev_bounds=bev_bounds,
        )
    final = _rows(outputs["final_traj"][0])
    l2 = None
    if gt_rows and len(gt_rows) == len(final):
        l2 = float(np.hypot(final[-1][0] - gt_rows[-1][0], final[-1][1] - gt_rows[-1][1]))
    return PlanSection(
        status="ok",
        reason=None,
        produced_by=produced_by,
        command=command,
        candidates=int(outputs["plan_cost"].shape[-1]),
        selected_index=int(outputs["selected_index"].reshape(-1)[0]),
        selected_traj=_rows(outputs["selected_traj"][0]),
        final_traj=final,
        gt_traj=gt_rows,
        l2_final_m=l2,
        bev_bounds=bev_bounds,
    )
