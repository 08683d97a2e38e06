"""``quantization_report``: how far the quantized graph drifts from the float one, per layer.

Per core layer: weight rounding error (synapses), overflow counts (neurons), boundary
saturations, and for every neuron node the fraction of spikes that differ from the float run.
Effect on outputs: segmentation IoU of the two argmax maps (vehicle class 1, over all frames)
and the planned trajectory's largest per-point L2 difference in metres. The float side is
``fold_batchnorm(float_graph)`` interpreted (BN folding changes nothing but float rounding).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np
import torch

from sad_deploy.errors import ExecutionError
from sad_deploy.interpret import evaluate, from_held
from sad_deploy.ir import LIF, Graph, Heaviside, Node
from sad_deploy.ir.tensor import Array
from sad_deploy.passes import fold_batchnorm
from sad_deploy.quant.lif import OverflowCounts
from sad_deploy.quant.qspec import QuantizedGraph, SynapseSpec
from sad_deploy.quant.reference import run_quantized


@dataclass(frozen=True, slots=True)
class LayerReport:
    """One node's quantization figures (None where a figure does not apply)."""

    node: str
    kind: str
    on_core: bool
    weight_rel_error: float | None = None
    weight_max_abs_error: float | None = None
    weights_zeroed: int | None = None
    exponents: tuple[int, ...] | None = None
    spike_mismatch: float | None = None  # fraction of spikes differing from the float run
    current_overflows: int = 0
    voltage_overflows: int = 0
    saturations: int = 0


@dataclass(frozen=True, slots=True)
class QuantReport:
    """Whole-graph quantization report (frozen; ``to_json_dict`` gives plain JSON types)."""

    profile: str
    layers: tuple[LayerReport, ...]
    segmentation_iou: float | None  # IoU of quantized vs float vehicle argmax (1 = identical)
    trajectory_l2_m: float | None  # max over points of ||final_traj_q - final_traj_f||_2
    min_spike_agreement: float  # min over neuron layers of 1 - spike_mismatch
    notes: tuple[str, ...] = ()

    def to_json_dict(self) -> dict[str, object]:
        """The report as JSON-able dicts, lists, numbers and strings."""
        return asdict(self)

    def layer(self, node: str) -> LayerReport:
        """The entry of ``node``."""
        for entry in self.layers:
            if entry.node == node:
                return entry
        raise KeyError(f"{node!r} has no layer entry; layers are neuron and synapse nodes")


def _iou(a: torch.Tensor, b: torch.Tensor) -> float:
    """IoU of the class-1 masks of two argmax maps (1.0 when both are empty)."""
    ma, mb = a == 1, b == 1
    union = int((ma | mb).sum())
    return 1.0 if union == 0 else int((ma & mb).sum()) / union


def _layer(
    qgraph: QuantizedGraph, node: str, mismatch: float | None, run_sat: Mapping[str, int],
    overflow: tuple[int, int],
) -> LayerReport:  # fmt: skip
    spec = qgraph.specs.get(node)
    kind = qgraph.graph.node(node).op.type_name
    common = dict(
        spike_mismatch=mismatch, saturations=run_sat.get(node, 0),
        current_overflows=overflow[0], voltage_overflows=overflow[1],
    )  # fmt: skip
    if isinstance(spec, SynapseSpec):
        err = spec.weight_error
        return LayerReport(
            node,
            kind,
            True,
            err.relative,
            err.max_abs,
            err.n_zeroed,
            spec.exponents,
            **common,  # type: ignore[arg-type]
        )
    return LayerReport(node, kind, spec is not None, **common)  # type: ignore[arg-type]


class FloatReference:
    """The float run's neuron outputs, kept as packed bits (spikes are 0/1), and its outputs.

    Fed node by node (``see``), so it can ride along any float run of the folded graph (the
    compile's calibration run) instead of interpreting the graph once more.
    """

    def __init__(self, folded: Graph, neurons: set[str]) -> None:
        self.neurons = neurons
        self.bits: dict[str, tuple[np.ndarray, torch.Size]] = {}
        self.other: dict[str, torch.Tensor] = {}  # a neuron output that is not 0/1
        self._bound = {v: k for k, v in folded.outputs.items() if k in _OUTPUTS}
        self.outputs: dict[str, torch.Tensor] = {}

    @classmethod
    def run(cls, folded: Graph, inputs: Mapping[str, Array], neurons: set[str]) -> FloatReference:
        """Interpret ``folded`` on ``inputs`` and keep what the report compares."""
        ref = cls(folded, neurons)
        for node, ins, out in evaluate(folded, inputs):
            ref.see(node, ins, out)
        return ref

    def see(self, node: Node, ins: Sequence[torch.Tensor], out: torch.Tensor) -> None:
        """Keep ``out`` of ``node`` if the report compares it (``ins`` is unused)."""
        if node.name in self.neurons:
            if bool(((out == 0) | (out == 1)).all()):
                flat = (out != 0).reshape(-1).numpy()
                self.bits[node.name] = (np.packbits(flat), out.shape)
            else:
                self.other[node.name] = out.clone()
        if node.name in self._bound:
            self.outputs[self._bound[node.name]] = out

    def mismatch(self, name: str, got: torch.Tensor) -> float:
        """Fraction of the elements of neuron ``name`` where ``got`` differs from the float run."""
        if name in self.other:
            want = self.other[name]
            return float((want != got).double().mean()) if want.numel() else 0.0
        packed, shape = self.bits[name]
        if got.shape != shape:
            raise ExecutionError(
                f"{name}: the float run held {list(shape)} but the quantized run "
                f"{list(got.shape)}; the quantized graph does not match the float one"
            )
        n = got.numel()
        if n == 0:
            return 0.0
        expect = np.unpackbits(packed, count=n).astype(bool)
        have = got.reshape(-1).numpy()
        fired = have != 0
        wrong = np.count_nonzero(expect != fired) + np.count_nonzero(fired & (have != 1))
        return float(wrong) / n


_OUTPUTS = ("segmentation", "final_traj")
"""Output keys whose float and quantized values the report compares."""


def report_neurons(graph: Graph) -> set[str]:
    """The neuron nodes whose spikes the report compares (LIF and Heaviside nodes)."""
    return {n.name for n in graph.nodes if isinstance(n.op, LIF | Heaviside)}


@dataclass(frozen=True, slots=True)
class QuantizedOutcome:
    """What one run of the quantized graph gave: outputs and the per-node figures."""

    outputs: Mapping[str, torch.Tensor]
    mismatches: Mapping[str, float]
    """Neuron node -> ``FloatReference.mismatch`` of its output."""
    saturations: Mapping[str, int]
    overflows: Mapping[str, OverflowCounts]


def quantization_report(
    qgraph: QuantizedGraph, float_graph: Graph, inputs: Mapping[str, Array]
) -> QuantReport:
    """Compare ``run_quantized(qgraph)`` with the float graph on one input dict.

    Both runs stream: the float run keeps its neuron spikes as packed bits, and the quantized
    run is compared with them node by node, so no run records every value.
    """
    folded = fold_batchnorm(float_graph)
    neurons = report_neurons(folded) & {n.name for n in qgraph.graph.nodes}
    ref = FloatReference.run(folded, inputs, neurons)
    mismatches: dict[str, float] = {}

    def observe(name: str, value: torch.Tensor) -> None:
        mismatches[name] = ref.mismatch(name, value)

    run = run_quantized(qgraph, inputs, observe=observe, watch=neurons)
    outcome = QuantizedOutcome(run.outputs, mismatches, run.saturations, run.overflows)
    return report_from(qgraph, folded, ref, outcome)


def report_from(
    qgraph: QuantizedGraph, folded: Graph, ref: FloatReference, got: QuantizedOutcome
) -> QuantReport:
    """The report of one quantized run against the float reference of the folded graph."""
    present = {n.name for n in qgraph.graph.nodes}
    layers = []
    worst = 1.0
    for node in folded.nodes:
        name = node.name
        if (name not in ref.neurons and name not in qgraph.specs) or name not in present:
            continue
        mismatch = got.mismatches.get(name) if name in ref.neurons else None
        if mismatch is not None:
            worst = min(worst, 1.0 - mismatch)
        counts = got.overflows.get(name)
        pair = (counts.current, counts.voltage) if counts is not None else (0, 0)
        layers.append(_layer(qgraph, name, mismatch, got.saturations, pair))
    return QuantReport(
        qgraph.profile, tuple(layers), *_output_effects(ref.outputs, got.outputs, folded), worst,
        tuple(qgraph.notes) + tuple(
            f"host group {g}: real input on a chip without graded spikes"
            for g in qgraph.host_groups
        ),
    )  # fmt: skip


def _output_effects(
    ref: Mapping[str, torch.Tensor], got: Mapping[str, torch.Tensor], graph: Graph
) -> tuple[float | None, float | None]:
    """(segmentation IoU, plan L2 in m) of the quantized outputs against the float ones."""
    iou = l2 = None
    if "segmentation" in ref and "segmentation" in got:
        want = from_held(ref["segmentation"], graph.meta(graph.outputs["segmentation"]))
        iou = _iou(want.argmax(2), got["segmentation"].argmax(2))
    if "final_traj" in ref and "final_traj" in got:
        want = from_held(ref["final_traj"], graph.meta(graph.outputs["final_traj"]))
        l2 = float((want - got["final_traj"]).double().norm(dim=-1).max())
    return iou, l2


__all__ = [
    "FloatReference",
    "LayerReport",
    "QuantReport",
    "QuantizedOutcome",
    "quantization_report",
    "report_from",
    "report_neurons",
]
