"""The deployment lowering (BN folded into the convs) and the measurement of what it changes.

``DEFAULT_PIPELINE`` keeps the float graph bitwise the torch model. Every chip folds BatchNorm
into the conv weights, which rounds them once; SAD's spiking layers amplify that rounding
chaotically (one ulp of weight noise flips about 1e-3 of tiny's spikes), so the fold is the
explicit ``lower`` stage of the compile, and its effect on the compile's own scene is measured
here: the unfolded and the folded float graphs run side by side, end to end, and every
spiking neuron's output is compared (``FoldEffect``, shown in the report's lowering section).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass

import torch

from sad_deploy.errors import PassError
from sad_deploy.interpret import compare_outputs
from sad_deploy.ir import BatchNorm, Graph, NeuronOp
from sad_deploy.passes import DEPLOY_LOWERING, pass_name, run_passes
from sad_deploy.pipeline.inputs import NodeObserver, evaluate, graph_outputs

PLAN_KEY = "final_traj"


def lower(graph: Graph) -> Graph:
    """``graph`` (after ``DEFAULT_PIPELINE``) as the chips run it: ``DEPLOY_LOWERING`` applied."""
    return run_passes(graph, DEPLOY_LOWERING)


def lowering_names() -> list[str]:
    """The lowering's pass names, in order."""
    return [pass_name(p) for p in DEPLOY_LOWERING]


@dataclass(frozen=True, slots=True)
class LayerFlips:
    """One spiking neuron node: its spikes (all steps) and how many the lowering flipped."""

    node: str
    spikes: int
    flipped: int

    @property
    def fraction(self) -> float:
        """Flipped fraction of the node's spike elements."""
        return self.flipped / self.spikes if self.spikes else 0.0


@dataclass(frozen=True, slots=True)
class FoldEffect:
    """What the lowering changed on one scene, the float graphs compared end to end."""

    batchnorms_folded: int
    layers: tuple[LayerFlips, ...]
    """Every spiking neuron node, in graph order."""
    output_rel_error: float
    """Largest relative error over the real graph outputs (``TensorDiff.max_rel_error``)."""
    worst_output: str | None
    """The output key with that error (None when every real output is bitwise equal)."""
    plan_l2_m: float | None
    """Largest per-point L2 distance between the two planned trajectories [m]."""

    @property
    def spikes(self) -> int:
        """Spike elements compared, over all layers."""
        return sum(x.spikes for x in self.layers)

    @property
    def flipped(self) -> int:
        """Spikes flipped, over all layers."""
        return sum(x.flipped for x in self.layers)

    @property
    def fraction(self) -> float:
        """Flipped fraction of all spikes."""
        return self.flipped / self.spikes if self.spikes else 0.0

    @property
    def worst(self) -> LayerFlips | None:
        """The layer with the largest flipped fraction (the first of ties), None if none flip."""
        worst = max(self.layers, key=lambda x: x.fraction, default=None)
        return worst if worst is not None and worst.flipped else None

    def summary(self) -> str:
        """One line: BNs folded, spikes flipped, the worst layer."""
        worst = self.worst
        where = "no layer flips" if worst is None else f"worst {worst.node} {worst.fraction:.2e}"
        return (
            f"{self.batchnorms_folded} BatchNorms folded; {self.flipped:,} of {self.spikes:,} "
            f"spikes flipped on the scene ({self.fraction:.2e}; {where})"
        )

    def format(self) -> str:
        """The summary, the outputs' drift, then one line per layer with flips."""
        plan = "n/a" if self.plan_l2_m is None else f"{self.plan_l2_m:.2e} m"
        lines = [
            self.summary(),
            f"real outputs up to {self.output_rel_error:.2e} relative ({self.worst_output}); "
            f"plan moved {plan}",
        ]
        lines += [
            f"  {x.node}: {x.flipped}/{x.spikes} ({x.fraction:.2e})"
            for x in self.layers
            if x.flipped
        ]
        return "\n".join(lines)


def _spiking(graph: Graph) -> list[str]:
    return [n.name for n in graph if isinstance(n.op, NeuronOp) and n.meta.kind == "spike"]


def _spikes(
    graph: Graph, inputs: Mapping[str, torch.Tensor], held: dict[str, torch.Tensor],
    observers: Sequence[NodeObserver] = (),
) -> Iterator[torch.Tensor]:  # fmt: skip
    """Each spiking neuron node's output as it is computed; fills ``held`` with output values."""
    bound = set(graph.outputs.values())
    for node, ins, out in evaluate(graph, inputs):
        for see in observers:
            see(node, ins, out)
        if node.name in bound:
            held[node.name] = out
        if isinstance(node.op, NeuronOp) and node.meta.kind == "spike":
            yield out


def _batchnorms(graph: Graph) -> int:
    return sum(isinstance(n.op, BatchNorm) for n in graph)


def measure_fold(
    unfolded: Graph, folded: Graph, inputs: Mapping[str, torch.Tensor],
    observers: Sequence[NodeObserver] = (),
) -> FoldEffect:  # fmt: skip
    """Run both graphs side by side on ``inputs`` and count the spikes the lowering flipped.

    Only the two runs' live values are held at a time (no layer is recorded). ``observers``
    see every node of the folded run, so measurements of the deployed float graph (the
    compile's calibration) need no run of their own.

    Raises:
        PassError: the graphs do not have the same spiking neuron nodes in the same order (a
            lowering may rewrite synapses and glue only).
    """
    names = _spiking(unfolded)
    if _spiking(folded) != names:
        raise PassError(
            f"lowering {lowering_names()} changed the spiking neuron nodes "
            f"({len(names)} before, {len(_spiking(folded))} after); a lowering may rewrite "
            "synapses and glue only"
        )
    held_a: dict[str, torch.Tensor] = {}
    held_b: dict[str, torch.Tensor] = {}
    deployed = _spikes(folded, inputs, held_b, observers)
    pairs = zip(_spikes(unfolded, inputs, held_a), deployed, strict=True)
    layers = tuple(
        LayerFlips(name, a.numel(), int((a != b).sum()))
        for name, (a, b) in zip(names, pairs, strict=True)
    )
    out_a = graph_outputs(unfolded, held_a, inputs)
    out_b = graph_outputs(folded, held_b, inputs)
    plan = None
    if PLAN_KEY in out_a and PLAN_KEY in out_b:
        plan = float((out_a[PLAN_KEY] - out_b[PLAN_KEY]).double().norm(dim=-1).max())
    real = [d for d in compare_outputs(out_a, out_b, unfolded).diffs if d.kind == "real"]
    worst = max(real, key=lambda d: d.max_rel_error, default=None)
    rel = 0.0 if worst is None else worst.max_rel_error
    key = None if worst is None or worst.bitwise else worst.key
    return FoldEffect(_batchnorms(unfolded) - _batchnorms(folded), layers, rel, key, plan)


__all__ = ["FoldEffect", "LayerFlips", "lower", "lowering_names", "measure_fold"]
