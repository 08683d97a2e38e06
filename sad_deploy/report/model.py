"""`CompileReport`: the pydantic model of `report.json`, the one thing every renderer reads.

Everything in it is a pure function of the compile's inputs (model, weights, profile, scene):
no timestamps, wall times or output paths, so equal inputs give byte-identical JSON
(`CompileReport.to_json`). A number a stage could not produce is `None` with the stage's
status and reason beside it; it is never filled in with a guess.
"""

from __future__ import annotations

import json
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

REPORT_SCHEMA = "sad_deploy.report/1"
Status = Literal["ok", "not available", "error"]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class StageRecord(_Model):
    """One pipeline stage: whether it ran, and why not."""

    name: str = Field(description="Stage name (trace, passes, calibrate, quantize, ...).")
    status: Status = Field(description="ok, not available (a dependency is missing) or error.")
    detail: str = Field(description="What the stage did, or why it did not.")


class ModelInfo(_Model):
    """The model that was compiled."""

    name: str = Field(description="Model config name (config `name`).")
    config: str = Field(description="Config YAML path, as given.")
    weights: str | None = Field(description="Weights file, or None for random weights.")
    weights_sha256: str | None = Field(description="SHA-256 of the weights file.")
    trained: bool = Field(description="False when random weights were used.")
    parameters: int = Field(description="Number of torch parameters of the model.")


class ProfileInfo(_Model):
    """The hardware profile compiled for."""

    name: str = Field(description="Profile name.")
    description: str | None = Field(description="The profile's own one-line description.")
    sha256: str | None = Field(description="SHA-256 of the profile YAML (None if unknown).")


class SceneInfo(_Model):
    """The scene the executor ran on."""

    source: str = Field(description="Scene file path, or `synthetic seed N`.")
    sha256: str | None = Field(description="SHA-256 of the scene file (None for synthetic).")
    command: str = Field(description="Driving command of the scene (LEFT/FORWARD/RIGHT).")


class GraphSummary(_Model):
    """The IR after tracing and passes."""

    nodes_traced: int = Field(description="Nodes straight out of the tracer.")
    nodes: int = Field(description="Nodes of the deployed graph (passes, then the lowering).")
    passes: list[str] = Field(description="Value-preserving passes run, in order.")
    params: int = Field(description="Parameter tensors.")
    param_values: int = Field(description="Parameter values (elements).")
    op_histogram: dict[str, int] = Field(description="Op type -> number of nodes.")
    inputs: dict[str, list[int]] = Field(description="Graph input -> per-step shape.")
    outputs: list[str] = Field(description="Graph output keys.")


class LayerFlipRow(_Model):
    """One spiking neuron node under the deployment lowering."""

    node: str
    spikes: int = Field(description="Spike elements of the node on the scene, all steps.")
    flipped: int = Field(description="How many of them the lowering flipped.")


class LoweringSection(_Model):
    """The deployment lowering (BN folded into the convs) and the spikes it flipped.

    Measured on the compile's scene: the float graph after the value-preserving passes and the
    float lowered graph, each run end to end, every spiking neuron node compared.
    """

    passes: list[str] = Field(description="Lowering passes run after the default passes.")
    batchnorms_folded: int
    spikes: int = Field(description="Spike elements compared, all spiking layers.")
    flipped: int = Field(description="Spikes that differ between the two runs.")
    flip_fraction: float = Field(description="flipped / spikes.")
    worst_layer: str | None = Field(description="Layer with the largest flipped fraction.")
    worst_layer_fraction: float = Field(description="Its flipped fraction (0 if none flip).")
    output_rel_error: float = Field(description="Largest relative error of a real output.")
    worst_output: str | None = Field(description="The output with it (None: all identical).")
    plan_l2_m: float | None = Field(description="Largest per-point shift of the plan [m].")
    layers: list[LayerFlipRow] = Field(description="Every spiking neuron node, graph order.")


class Accounting(_Model):
    """One energy accounting of a plan."""

    method: str = Field(description="profile, exact_45nm, paper_formula or ann_counterpart.")
    title: str = Field(description="Human-readable name.")
    status: Status
    reason: str | None = Field(description="Why the total is missing, when it is.")
    total_mj: float | None = Field(description="Energy per plan [mJ].")
    lower_bound: bool = Field(
        default=False,
        description="True when terms are left out of the total (listed in the section's "
        "`excluded`, for example charges whose profile value is null).",
    )
    terms_mj: dict[str, float] = Field(description="Breakdown by term [mJ].")
    ops: dict[str, float] = Field(description="Operation counts behind the terms.")
    source: str = Field(description="Where the per-operation costs come from.")


class ProfileValue(_Model):
    """A profile value an energy or latency figure used."""

    path: str = Field(description="Field path in the profile (energy.synop_pj, ...).")
    value: float
    kind: str | None = Field(description="spec, vendor, meas, sim, est or derived.")
    src: str | None = Field(description="Source key in the profile's `sources`.")
    count: float = Field(description="How many events were charged at this value.")
    term: str = Field(description="The energy or latency term it went into.")
    flagged: bool = Field(description="True for our estimates (est, derived) or fallbacks.")


class EnergySection(_Model):
    """Energy per plan: four accountings side by side."""

    accountings: list[Accounting]
    values_used: list[ProfileValue] = Field(description="Profile values behind `profile`.")
    excluded: list[str] = Field(description="Terms left out of the profile total, with why.")
    mac_site: str | None = Field(description="Where real-input synapse ops run (chip/core/host).")


class LatencySection(_Model):
    """Latency per plan on the profile's time-step model."""

    status: Status
    reason: str | None
    total_s: float | None = Field(description="Latency per plan [s].")
    excluded: list[str] = Field(
        default_factory=list,
        description="Events whose time is unknown (null in the profile) and left out; when "
        "present, `total_s` is a lower bound.",
    )
    mode: str | None = Field(description="Time-step mode of the profile.")
    breakdown_s: dict[str, float | None] = Field(description="compute/network/barrier/host [s].")
    per_step_s: list[float] = Field(description="Length of each global time step [s].")
    critical_core: int | None = Field(description="Core critical in the most steps.")
    critical_core_chip: int | None
    critical_core_xyz: list[int] | None = Field(description="Global mesh position (x, y, z).")
    tiles_used: int | None
    values_used: list[ProfileValue]
    notes: list[str]


class LayerRow(_Model):
    """One synapse or neuron node of the graph."""

    name: str
    op: str = Field(description="Op type.")
    input_kind: str = Field(description="spike or real: decides AC vs MAC.")
    steps: int = Field(description="Time steps the node runs.")
    shape: list[int] = Field(description="Per-step output shape.")
    flops: int = Field(description="Dense multiply-accumulates per plan (0 for neurons).")
    input_rate: float | None = Field(description="Non-zero fraction of the input (calibration).")
    firing_rate: float | None = Field(description="Output spikes per neuron per step.")
    ac: int | None = Field(description="Synaptic events counted by the executor.")
    mac_dense: int | None
    mac_effective: int | None
    energy_mj: float | None = Field(description="Dynamic profile energy of the node [mJ].")
    energy_share: float | None = Field(description="Share of the dynamic profile energy.")
    quant_error: float | None = Field(description="Relative quantization error of the node.")
    on_host: bool = Field(description="Placed on the host (not on cores).")
    source: str = Field(description="torch module path and file:line.")


class CoreTable(_Model):
    """The used cores as columns (one entry per core, sorted by core id)."""

    core: list[int] = Field(description="System-wide core id (chip-major).")
    chip: list[int]
    tile_x: list[int] = Field(description="Tile column on its chip's mesh.")
    tile_y: list[int] = Field(description="Tile row on its chip's mesh.")
    neurons: list[int] = Field(description="Neurons placed on the core.")
    slices: list[int] = Field(description="Neuron-group slices placed on the core.")
    packets: list[int] | None = Field(description="Spike packets sent (executor counts).")
    synaptic_events: list[int] | None = Field(description="ACs + on-core MACs (executor).")


class PlacementSection(_Model):
    """Cores and chips used."""

    status: Status
    reason: str | None
    strategy: str | None
    cores_used: int | None
    chips_used: int | None
    core_lower_bound: int | None
    cores_per_chip: int | None
    chip_shape: list[int]
    host_groups: list[str]
    host_nodes: int | None
    traffic: dict[str, float] = Field(description="Expected traffic per step (partitioner).")
    measured_traffic: dict[str, int] = Field(
        default_factory=dict,
        description="Traffic the executor counted over the whole plan (packets include the "
        "partial sums of layers split by input channel).",
    )
    cores: CoreTable
    notes: list[str]


class QuantizationSection(_Model):
    """Quantization onto the profile's numerics."""

    status: Status
    reason: str | None
    summary: dict[str, float | int | str] = Field(description="Headline numbers.")
    layer_errors: dict[str, float] = Field(description="Node -> relative error.")


class PlanSection(_Model):
    """The plan the graph chose on the scene."""

    status: Status
    reason: str | None
    produced_by: str = Field(description="executor (backend) or reference interpreter.")
    command: str
    candidates: int
    selected_index: int | None
    selected_traj: list[list[float]] = Field(description="(T, 3): x right, y forward, heading.")
    final_traj: list[list[float]] = Field(description="Refined trajectory (T, 3).")
    gt_traj: list[list[float]] = Field(description="Expert trajectory of the scene, t = 1..T.")
    l2_final_m: float | None = Field(description="L2 of the final point to the expert [m].")
    bev_bounds: list[list[float]] = Field(
        description="BEV grid (low, high, step) [m] along x (forward) and y (left)."
    )


class CompileReport(_Model):
    """Everything `sad-deploy compile` found, in one deterministic document."""

    schema_id: Literal["sad_deploy.report/1"] = Field("sad_deploy.report/1", alias="schema")
    tool_version: str
    model: ModelInfo
    profile: ProfileInfo
    scene: SceneInfo
    warnings: list[str] = Field(description="Loud caveats (random weights, missing stages).")
    stages: list[StageRecord]
    graph: GraphSummary
    lowering: LoweringSection | None = Field(
        default=None, description="The deployment lowering's effect (None in older reports)."
    )
    quantization: QuantizationSection
    placement: PlacementSection
    energy: EnergySection
    latency: LatencySection
    layers: list[LayerRow]
    plan: PlanSection
    outputs_file: str | None = Field(description="Artifact file with the run's BEV outputs.")

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    def to_json(self) -> str:
        """Deterministic compact JSON text: sorted keys, no spaces, trailing newline."""
        data = self.model_dump(mode="json", by_alias=True)
        return json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=False) + "\n"

    @classmethod
    def from_json(cls, text: str) -> CompileReport:
        """Parse `to_json` output (pydantic validation errors propagate)."""
        return cls.model_validate_json(text)

    def accounting(self, method: str) -> Accounting:
        """The energy accounting named `method`."""
        for a in self.energy.accountings:
            if a.method == method:
                return a
        raise KeyError(method)


def report_schema() -> dict[str, object]:
    """The JSON Schema of `report.json`."""
    schema = CompileReport.model_json_schema(by_alias=True)
    schema["$id"] = REPORT_SCHEMA
    return schema


def schema_json() -> str:
    """`report_schema()` as deterministic JSON text."""
    return json.dumps(report_schema(), sort_keys=True, indent=2) + "\n"
