"""Calibration of a float graph, and the host/core rule the quantizer shares with the partitioner.

`calibrate_graph` runs the BN-folded float graph (the interpreter, streamed) on a few inputs
and keeps, for every real value, max |x| and min x (`RangeMeter`). The quantizer uses them for the
payload scales of real tensors that cross onto cores (graded spikes) and to size each neuron
group's membrane unit so that no state register overflows on those inputs.

Placement rule (`split_groups`), the partitioner's own (``partition.mapper``): the neuron groups
are ``partition.find_groups(graph)``; a group with a real-valued host term runs on the host when
the profile cannot receive graded input (``not profile.accepts_graded_input``), and so do all
nodes it owns; every other group runs on cores. Nodes in no core group (host ops, values with
several readers, spike routing glue) stay float.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch

from sad_deploy.hwprofile import HardwareProfile
from sad_deploy.interpret import evaluate, to_held
from sad_deploy.ir.graph import Graph
from sad_deploy.ir.tensor import Array
from sad_deploy.partition import NeuronGroup, find_groups
from sad_deploy.passes import fold_batchnorm
from sad_deploy.quant.qspec import CalibrationStats


class RangeMeter:
    """Running max |x| and min x of every real value of a graph, fed one value at a time.

    The interpreter's values stream past (`interpret.evaluate`), so calibration keeps two
    floats per value instead of every tensor (official SAD: tens of GB with ``record="all"``).
    """

    def __init__(self, graph: Graph) -> None:
        self.graph = graph
        self.absmax: dict[str, float] = {}
        self.minimum: dict[str, float] = {}
        self.samples = 0

    def see(self, name: str, value: torch.Tensor) -> None:
        """Take value ``name`` into the ranges (spike, integer and empty values are skipped)."""
        if not value.is_floating_point() or value.numel() == 0:
            return
        if self.graph.meta(name).kind != "real":
            return
        a, m = float(value.abs().max()), float(value.min())
        self.absmax[name] = max(self.absmax.get(name, 0.0), a)
        self.minimum[name] = min(self.minimum.get(name, m), m)

    def see_inputs(self, inputs: Mapping[str, Array]) -> None:
        """Take the graph inputs of one sample into the ranges, and count the sample."""
        for i in self.graph.inputs:
            self.see(i.name, to_held(inputs[i.name], i.meta, f"input %{i.name}"))
        self.samples += 1

    def run(self, inputs: Mapping[str, Array]) -> None:
        """Interpret the graph on one input dict, seeing its inputs and every node's value."""
        self.see_inputs(inputs)
        for node, _, out in evaluate(self.graph, inputs):
            self.see(node.name, out)

    def stats(self) -> CalibrationStats:
        """The ranges seen so far."""
        return CalibrationStats(dict(self.absmax), dict(self.minimum), self.samples)


def calibrate_graph(graph: Graph, inputs: Sequence[Mapping[str, Array]]) -> CalibrationStats:
    """Max |x| and min x of every real value of ``fold_batchnorm(graph)`` over ``inputs``."""
    meter = RangeMeter(fold_batchnorm(graph))
    for sample in inputs:
        meter.run(sample)
    return meter.stats()


def split_groups(
    graph: Graph, profile: HardwareProfile
) -> tuple[tuple[NeuronGroup, ...], tuple[str, ...], dict[str, str]]:
    """(core groups, host group names, LIFMembrane -> owning LIF) by the partitioner's rule."""
    found = find_groups(graph)
    if profile.accepts_graded_input:
        host: tuple[str, ...] = ()
    else:
        host = tuple(
            g.name
            for g in found.groups
            if any(graph.meta(t.value).kind != "spike" for t in g.host_terms())
        )
    core = tuple(g for g in found.groups if g.name not in host)
    return core, host, dict(found.membrane_owner)


def stat(stats: CalibrationStats, name: str) -> float:
    """max |x| of value ``name`` (0 when it never appeared, e.g. an all-spike value)."""
    return float(stats.absmax.get(name, 0.0))


def is_signed(stats: CalibrationStats, name: str) -> bool:
    """Whether value ``name`` went negative on the calibration inputs."""
    return float(stats.minimum.get(name, 0.0)) < 0.0


def as_int_param(values: torch.Tensor, bits: int) -> torch.Tensor:
    """``values`` (int64) in the narrowest of int8/int16/int32 holding ``bits`` signed bits."""
    for dtype, width in ((torch.int8, 8), (torch.int16, 16), (torch.int32, 32)):
        if bits <= width:
            return values.to(dtype)
    return values
