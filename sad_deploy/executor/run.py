"""``run``: execute a graph as a neuromorphic chip would and count every operation that happens.

Nodes run in topological order; inside a node the time steps run in order, neuron state is
threaded explicitly from step to step (``state``) and every count lands in a
(node, core, global step) cell (``schedule`` decides the global step). Values are freed after
their last reader. Outputs use the interpreter's layout and keys (``interpret``).
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import torch

from sad_deploy.counts import HOST, CountAccumulator, CountTable, OpCounts
from sad_deploy.counts.core_steps import CoreSteps
from sad_deploy.errors import ExecutionError
from sad_deploy.executor.counting import value_bytes
from sad_deploy.executor.integer import IntegerValues, host_inputs, run_core
from sad_deploy.executor.nodes import BACKENDS, HANDLERS, Backend, Context, generic
from sad_deploy.executor.schedule import global_starts, n_global_steps
from sad_deploy.executor.sites import Side, Sites, VirtualSites
from sad_deploy.executor.state import NeuronState
from sad_deploy.hwprofile import HardwareProfile, load_profile
from sad_deploy.interpret import (
    Record,
    from_held,
    last_reads,
    params_as_tensors,
    recorded_names,
    to_held,
)
from sad_deploy.ir import Array, Graph
from sad_deploy.partition import Placement
from sad_deploy.quantize import OverflowCounts, QuantizedGraph


@dataclass(frozen=True, slots=True, eq=False)
class RunResult:
    """Outputs, counts per (node, core, step), final neuron state and the step schedule."""

    outputs: Mapping[str, torch.Tensor]
    """Graph outputs by key plus recorded values under ``"%name"`` (``interpret``'s layout)."""
    counts: CountTable
    state: NeuronState
    """V_T of every LIF node (feed it back as ``run(..., state=...)`` to continue)."""
    n_steps: int
    starts: Mapping[str, int]
    """Value name -> global step of its local step 0."""
    backend: Backend
    overflows: Mapping[str, OverflowCounts] = field(default_factory=dict)
    """Quantized graphs: core neuron node -> elements that left the current/voltage width."""
    saturations: Mapping[str, int] = field(default_factory=dict)
    """Quantized graphs: core node -> input elements clamped by a boundary conversion."""

    @property
    def recorded(self) -> Mapping[str, torch.Tensor]:
        """The recorded intermediates (keys ``"%name"``)."""
        return MappingProxyType({k: v for k, v in self.outputs.items() if k.startswith("%")})

    @property
    def total(self) -> OpCounts:
        """All counts summed."""
        return self.counts.total

    @property
    def per_node(self) -> Mapping[str, OpCounts]:
        """Counts by node."""
        return self.counts.by_node

    @property
    def per_core(self) -> Mapping[int | None, OpCounts]:
        """Counts by core (``HOST`` = None for host work)."""
        return self.counts.by_core

    @property
    def per_step(self) -> Mapping[int, OpCounts]:
        """Counts by global step."""
        return self.counts.by_step

    @property
    def per_core_steps(self) -> Mapping[int, tuple[OpCounts, ...]]:
        """Core -> counts of every global step (zeros where idle), the input of ``latency``."""
        return self.counts.per_core_steps(self.n_steps)

    @property
    def core_steps(self) -> CoreSteps:
        """``per_core_steps`` as arrays of the cells that hold counts (latency's fast input)."""
        return self.counts.core_steps(self.n_steps)

    @property
    def host_flops(self) -> int:
        """FLOPs of the work done on the host."""
        return self.counts.host.host_flops


def _check_inputs(graph: Graph, inputs: Mapping[str, Array], backend: str) -> None:
    if backend not in BACKENDS:
        raise ExecutionError(f"backend {backend!r} is unknown; use one of {BACKENDS}")
    missing = [i.name for i in graph.inputs if i.name not in inputs]
    extra = sorted(set(inputs) - {i.name for i in graph.inputs})
    if missing or extra:
        raise ExecutionError(
            f"graph inputs missing {missing}, unexpected {extra}; "
            f"pass exactly {[i.name for i in graph.inputs]}"
        )


def _sites(graph: Graph, placement: Placement | None, profile: HardwareProfile | None) -> Sites:
    if placement is None:
        return VirtualSites(graph)
    from sad_deploy.executor.placed import PlacedSites

    return PlacedSites(graph, placement, profile or load_profile(placement.profile))


class _Boundary:
    """Bytes crossing the host/core boundary, each value once per direction."""

    def __init__(self, ctx: Context) -> None:
        self.ctx = ctx
        self.seen: set[tuple[str, str]] = set()

    def side(self, name: str) -> Side:
        return "host" if self.ctx.graph.is_input(name) else self.ctx.sites.side(name)

    def cross(self, value: str, x: torch.Tensor, reader: Side, at: str) -> None:
        src = self.side(value)
        if "route" in (src, reader):
            src = "core" if src == "route" else src
            reader = "core" if reader == "route" else reader
        if src == reader or (value, reader) in self.seen:
            return
        self.seen.add((value, reader))
        meta = self.ctx.graph.meta(value)
        size = torch.empty(0, dtype=x.dtype).element_size()
        start = self.ctx.starts[value]
        for t in range(x.shape[0]):
            n = value_bytes(size, x[t], meta.kind == "spike")
            counts = OpCounts(host_bytes_in=n) if reader == "core" else OpCounts(host_bytes_out=n)
            self.ctx.acc.add(at, HOST, start + t, counts)


Observe = Callable[[str, torch.Tensor], None]
"""Sees a watched node's float view (held layout, ``(T, *shape)``) as it is made."""


def _execute(
    ctx: Context, boundary: _Boundary, ints: IntegerValues | None, values: dict[str, torch.Tensor],
    drops: Mapping[int, list[str]], watch: tuple[Observe | None, Collection[str]],
    progress: Callable[[int, int], None] | None,
) -> None:  # fmt: skip
    """Every node in order: integers for quantized core nodes, floats elsewhere."""
    graph = ctx.graph
    observe, watched = watch
    for index, node in enumerate(graph.nodes):
        ins = tuple(values[v] for v in node.inputs)
        reader = ctx.sites.side(node.name)
        for name, x in zip(node.inputs, ins, strict=True):
            boundary.cross(name, x, reader, node.name)
        if ints is not None and node.name in ints.q.specs:
            values[node.name] = run_core(ctx, ints, node, ins)
        else:
            if ints is not None:
                ins = host_inputs(ctx, ints, node, ins)
            values[node.name] = HANDLERS.get(type(node.op), generic)(ctx, node, ins)
        ctx.note_fresh(node, values[node.name], ins)
        if observe is not None and node.name in watched:
            out = values[node.name]
            observe(node.name, out if ints is None else ints.real(ctx, node.name, out))
        for name in drops.get(index, ()):
            values.pop(name, None)
        if progress is not None:
            progress(index + 1, len(graph.nodes))
    for value in dict.fromkeys(graph.outputs.values()):
        boundary.cross(value, values[value], "host", value)


def _outputs(
    ctx: Context, ints: IntegerValues | None, values: dict[str, torch.Tensor], recorded: set[str]
) -> dict[str, torch.Tensor]:
    """Outputs by key and recorded values as ``"%name"``, in the external (float) layout."""
    graph = ctx.graph

    def view(name: str) -> torch.Tensor:
        x = values[name] if ints is None else ints.real(ctx, name, values[name])
        return from_held(x, graph.meta(name))

    outputs = {key: view(v) for key, v in graph.outputs.items()}
    outputs.update({f"%{n}": view(n) for n in sorted(recorded)})
    return outputs


def run(
    graph: Graph | QuantizedGraph,
    inputs: Mapping[str, Array],
    placement: Placement | None = None,
    backend: Backend = "dense",
    record: Record = (),
    *,
    profile: HardwareProfile | None = None,
    state: NeuronState | None = None,
    observe: Observe | None = None,
    watch: Collection[str] = (),
    progress: Callable[[int, int], None] | None = None,
) -> RunResult:
    """Run ``graph`` on ``inputs``, counting per node, core and global time step.

    Args:
        graph: a float graph, or a ``QuantizedGraph`` (core nodes then run in the profile's
            integers, exactly as ``run_quantized``; outputs are shown as floats).
        placement: where neurons live; None puts everything on one virtual core (host ops on
            the host) and counts no routing.
        backend: "dense" (torch kernels, counts derived from the tensors) or "event" (spikes
            scattered through the synapse tables, counts from the events).
        record: value names (or "all") returned as ``"%name"`` besides the outputs.
        profile: the placement's hardware profile (default: loaded by the placement's name).
        state: initial membranes of LIF nodes without a ``v0`` input (default: reset).
        observe: called with (name, float view) of every node in ``watch`` as it is made,
            for comparisons that must not record every value (official SAD: ~9 GB of spikes).
        progress: called with (nodes done, nodes) after every node.

    Raises:
        ExecutionError: bad inputs, backend or record names; a kernel failure.
        UnsupportedOpError: an op type without a kernel.
    """
    ints = None
    if isinstance(graph, QuantizedGraph):
        ints = None if graph.is_identity else IntegerValues(graph)
        graph = graph.graph
    _check_inputs(graph, inputs, backend)
    recorded = recorded_names(graph, record)
    keep = recorded | set(graph.outputs.values())
    drops = last_reads(graph, keep)
    starts = global_starts(graph)
    sites = _sites(graph, placement, profile)
    ctx = Context(graph, params_as_tensors(graph), backend, sites, starts, CountAccumulator(),
                  state or {})  # fmt: skip
    ctx.overwritable = {n.name for n in graph.nodes} - keep
    ctx.float_reference = ints is not None
    boundary = _Boundary(ctx)
    values = {
        i.name: to_held(inputs[i.name], i.meta, f"graph input %{i.name}") for i in graph.inputs
    }
    with torch.no_grad():
        _execute(ctx, boundary, ints, values, drops, (observe, set(watch)), progress)
    outputs = _outputs(ctx, ints, values, recorded)
    return RunResult(
        outputs=MappingProxyType(outputs),
        counts=ctx.acc.freeze(),
        state=MappingProxyType(dict(ctx.state_out)),
        n_steps=n_global_steps(graph, starts),
        starts=MappingProxyType(starts),
        backend=backend,
        overflows=MappingProxyType({} if ints is None else dict(ints.overflows)),
        saturations=MappingProxyType({} if ints is None else dict(ints.saturations)),
    )
