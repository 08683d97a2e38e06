"""Scene -> graph inputs, and the calibration run of the reference interpreter.

The calibration run interprets the float graph once on a scene and keeps, instead of the
intermediate tensors, two numbers per node: the non-zero fraction of a synapse op's input and
the firing rate of a neuron op's output. Values are freed after their last reader, so the run
needs no more memory than the interpreter itself.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import torch

from sad_deploy.data.synthetic import Sample, collate
from sad_deploy.errors import DataError
from sad_deploy.interpret import evaluate, from_held
from sad_deploy.ir import Graph, NeuronOp, Node, SynapseOp
from sad_deploy.quant.graph_calib import RangeMeter
from sad_deploy.quant.qspec import CalibrationStats
from sad_deploy.sad import SADConfig
from sad_deploy.tracing import planning_candidates

SCENE_FIELDS = {
    "image": "image",
    "intrinsics": "intrinsics",
    "extrinsics": "extrinsics",
    "future_egomotion": "future_egomotion",
    "target_point": "target_point",
}
"""Graph input -> scene field it is read from unchanged (``trajs`` is built from two)."""


def graph_inputs(graph: Graph, sample: Sample, cfg: SADConfig) -> dict[str, torch.Tensor]:
    """The graph's inputs from one scene sample (batch 1), checked against the graph.

    Raises:
        DataError: the scene lacks a field, or its tensors do not have the graph's shapes.
    """
    batch = collate([sample])
    out: dict[str, torch.Tensor] = {}
    for gi in graph.inputs:
        if gi.name == "trajs":
            traj, cmd = batch.get("sample_trajectory"), batch.get("command")
            if not isinstance(traj, torch.Tensor) or not isinstance(cmd, list):
                raise DataError("the scene has no sample_trajectory/command for the planner")
            value = planning_candidates(traj, cmd, cfg)
        else:
            field = SCENE_FIELDS.get(gi.name, gi.name)
            raw = batch.get(field)
            if not isinstance(raw, torch.Tensor):
                raise DataError(f"the scene has no tensor {field!r} for graph input {gi.name!r}")
            value = raw.float()
        if tuple(value.shape) != gi.meta.shape:
            raise DataError(
                f"scene field for graph input {gi.name!r} has shape {list(value.shape)}, the "
                f"graph expects {list(gi.meta.shape)}; use a scene made for this model "
                "(SceneConfig.for_model(cfg)) or `--seed N` for a synthetic one"
            )
        out[gi.name] = value
    return out


@dataclass(frozen=True, slots=True)
class Calibration:
    """What the float reference run measured on one scene."""

    outputs: Mapping[str, torch.Tensor]
    input_rates: Mapping[str, float]
    """Synapse node -> fraction of its input elements (all steps) that are non-zero."""
    firing_rates: Mapping[str, float]
    """Spiking neuron node -> spikes per neuron per step."""
    ranges: CalibrationStats
    """max |x| and min x of every real value: the quantizer's calibration on this scene."""


def graph_outputs(
    graph: Graph, held: Mapping[str, torch.Tensor], inputs: Mapping[str, torch.Tensor]
) -> dict[str, torch.Tensor]:
    """Output key -> value in the external layout, from held node values (or the inputs)."""
    return {
        k: from_held(held[v], graph.meta(v)) if v in held else inputs[v]
        for k, v in graph.outputs.items()
    }


NodeObserver = Callable[[Node, Sequence[torch.Tensor], torch.Tensor], None]
"""Sees (node, held inputs, held output) of a float run, node by node (``evaluate``'s items)."""


class CalibrationMeter:
    """Streams one float run of a graph into a ``Calibration`` (``see`` is a NodeObserver)."""

    def __init__(self, graph: Graph, inputs: Mapping[str, torch.Tensor]) -> None:
        self.graph, self.inputs = graph, inputs
        self._bound = set(graph.outputs.values())
        self._held: dict[str, torch.Tensor] = {}
        self._in_rates: dict[str, float] = {}
        self._fire: dict[str, float] = {}
        self._meter = RangeMeter(graph)
        self._meter.see_inputs(inputs)

    def see(self, node: Node, ins: Sequence[torch.Tensor], out: torch.Tensor) -> None:
        """Measure one node's input rate, firing rate and range; keep graph outputs."""
        if isinstance(node.op, SynapseOp):
            x = ins[0]
            self._in_rates[node.name] = float((x != 0).sum()) / max(x.numel(), 1)
        if isinstance(node.op, NeuronOp) and node.meta.kind == "spike":
            self._fire[node.name] = float(out.double().mean()) if out.numel() else 0.0
        self._meter.see(node.name, out)
        if node.name in self._bound:
            self._held[node.name] = out

    def result(self) -> Calibration:
        """What the run measured (call after its last node)."""
        outputs = graph_outputs(self.graph, self._held, self.inputs)
        return Calibration(outputs, dict(self._in_rates), dict(self._fire), self._meter.stats())


def calibrate(graph: Graph, inputs: Mapping[str, torch.Tensor]) -> Calibration:
    """Interpret ``graph`` on ``inputs``, measuring input and firing rates and value ranges."""
    meter = CalibrationMeter(graph, inputs)
    for node, ins, out in evaluate(graph, inputs):
        meter.see(node, ins, out)
    return meter.result()
