"""Graph passes: pure ``Graph -> Graph`` functions, one per module, run in one explicit order.

``run_passes(graph, passes=DEFAULT_PIPELINE)`` verifies the input, runs each pass and verifies
its result; an error names the pass.

``DEFAULT_PIPELINE`` holds only value-preserving passes: on any input the interpreter gives
bitwise the same outputs and the same spikes at every neuron before and after each of them, so
the compiled float graph is the torch model's arithmetic exactly. Its order, and why:

1. ``eliminate_dead_code``: do no work on values no output needs;
2. ``fold_constants``: constant-only subgraphs become parameters before pattern passes look;
3. ``dedupe_repeat``: the first convs (and their BatchNorms) on the repeated image run once;
4. ``eliminate_dead_code``: drop the Constants, RepeatTs and parameters the others orphaned;
5. ``group_neurons``: annotate the neuron groups the partitioner maps onto cores (last: group
   membership follows each value's readers, which the passes above change).

``DEPLOY_LOWERING`` is what every chip needs on top: ``fold_batchnorm`` (chips have no BN
unit). Folding rounds the weights once, which flips spikes downstream (SAD amplifies one ulp
chaotically), so it is not a default pass: ``sad_deploy.pipeline.lower`` runs it as the
compile's ``lower`` stage and measures the spikes it flips per layer for the report. The fold
keeps the group annotation (the folded conv keeps its node), so no regrouping follows.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import TypeAlias

from sad_deploy.errors import GraphError, PassError, SadDeployError
from sad_deploy.ir.graph import Graph
from sad_deploy.ir.verify import verify
from sad_deploy.passes.dedupe_repeat import PER_STEP_STATELESS, dedupe_repeat
from sad_deploy.passes.eliminate_dead_code import eliminate_dead_code
from sad_deploy.passes.fold_batchnorm import FOLDABLE, fold_batchnorm
from sad_deploy.passes.fold_constants import fold_constants
from sad_deploy.passes.group_neurons import group_neurons

Pass: TypeAlias = Callable[[Graph], Graph]

DEFAULT_PIPELINE: tuple[Pass, ...] = (
    eliminate_dead_code,
    fold_constants,
    dedupe_repeat,
    eliminate_dead_code,
    group_neurons,
)

DEPLOY_LOWERING: tuple[Pass, ...] = (fold_batchnorm,)
"""Run after ``DEFAULT_PIPELINE`` to get the graph a chip executes (changes float rounding)."""


def pass_name(p: Pass) -> str:
    """The pass's function name (through ``functools.partial``)."""
    while isinstance(p, functools.partial):
        p = p.func
    return getattr(p, "__name__", repr(p))


def run_passes(graph: Graph, passes: Sequence[Pass] = DEFAULT_PIPELINE) -> Graph:
    """Run ``passes`` in order, verifying the input and every result.

    Raises:
        PassError: the input graph is invalid, or a pass produced an invalid graph (a bug in
            that pass); the message names the pass.
        SadDeployError: a pass refused (same type as raised, message prefixed with the pass).
    """
    try:
        verify(graph)
    except GraphError as exc:
        raise PassError(f"run_passes: the input graph is invalid: {exc}") from exc
    for p in passes:
        name = pass_name(p)
        try:
            graph = p(graph)
        except SadDeployError as exc:
            raise type(exc)(f"pass {name}: {exc}") from exc
        except Exception as exc:  # a bug: keep the traceback, say where it happened
            exc.add_note(f"raised in graph pass {name}")
            raise
        try:
            verify(graph)
        except GraphError as exc:
            raise PassError(
                f"pass {name} produced an invalid graph: {exc}; this is a bug in {name}"
            ) from exc
    return graph


__all__ = [
    "DEFAULT_PIPELINE",
    "DEPLOY_LOWERING",
    "FOLDABLE",
    "PER_STEP_STATELESS",
    "Pass",
    "dedupe_repeat",
    "eliminate_dead_code",
    "fold_batchnorm",
    "fold_constants",
    "group_neurons",
    "pass_name",
    "run_passes",
]
