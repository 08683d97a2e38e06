"""Per-node execution and counting, one handler per op kind (``HANDLERS``, keyed by op type).

Handlers take the run context, the node and its held ``(T, *shape)`` inputs and return the held
output; they add the node's counts per (core, global step) to the context's accumulator.
Synapse ops run event-driven (``event`` backend, spike input) or with the interpreter's dense
kernel; both count from the same definitions (``counting``). Neuron ops run step by step with
explicit state (``state``); everything else uses the interpreter's kernel table.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import torch

from sad_deploy.counts import CoreId, CountAccumulator, OpCounts
from sad_deploy.executor.counting import (
    SynapseTable,
    binary_count,
    events_per_output,
    host_flops,
    synapse_step_counts,
    synapse_step_events,
    synapse_table,
)
from sad_deploy.executor.event import synapse_events
from sad_deploy.executor.parts import PartCounter, Pending
from sad_deploy.executor.sites import Sites
from sad_deploy.executor.split import ConvTileEvents, Splitter
from sad_deploy.executor.state import (
    NeuronKey,
    NeuronState,
    fires_only_where_driven,
    initial_membrane,
    lif_step_into,
    neuron_key,
    run_lif,
)
from sad_deploy.interpret import run_node
from sad_deploy.ir import (
    LIF,
    Add,
    BatchNorm,
    Conv2d,
    Graph,
    Heaviside,
    LIFMembrane,
    Linear,
    Node,
    Op,
)
from sad_deploy.kernels.base import TORCH_DTYPES, optional
from sad_deploy.kernels.elementwise import add_into, batchnorm_into

Backend = Literal["dense", "event"]
BACKENDS: tuple[Backend, ...] = ("dense", "event")


Inputs = tuple[torch.Tensor, ...]


@dataclass
class Context:
    """Everything one run shares between nodes (mutable: it is the run's working memory)."""

    graph: Graph
    params: Mapping[str, torch.Tensor]
    backend: Backend
    sites: Sites
    starts: Mapping[str, int]
    acc: CountAccumulator
    state_in: NeuronState
    state_out: dict[str, torch.Tensor] = field(default_factory=dict)
    membranes: dict[NeuronKey, torch.Tensor] = field(default_factory=dict)
    tables: dict[str, SynapseTable] = field(default_factory=dict)
    conv_tiles: dict[str, ConvTileEvents] = field(default_factory=dict)
    pending: Pending = field(default_factory=dict)
    """Partial sums of split groups whose last split op has not run yet (``parts``)."""

    float_reference: bool = False
    """The float nodes of a quantized program: they must equal ``run_quantized`` bit for bit,
    so they take the interpreter's dense kernel in both backends (their events still count)."""

    overwritable: set[str] = field(default_factory=set)
    """Values a single reader may overwrite: temporaries (not inputs, outputs or recorded)
    that own their memory (``note_fresh``)."""

    owned: set[str] = field(default_factory=set)
    """Nodes whose handler made the output's memory itself (a kernel's fresh result, possibly
    viewed with a time axis, or an input it took over by ``can_overwrite``)."""

    def note_fresh(self, node: Node, out: torch.Tensor, ins: Inputs) -> None:
        """Keep ``node`` overwritable only if its output shares memory with nothing else.

        Kernels may return views or their input itself (a reshape, an identity cast); those
        outputs alias another value, the caller's inputs or a parameter and are never reused,
        except where the handler owns the output (``owned``) and every input it shares memory
        with was this node's to overwrite.
        """
        ptr = out.untyped_storage().data_ptr()
        shared = [n for n, x in zip(node.inputs, ins, strict=True)
                  if x.untyped_storage().data_ptr() == ptr]  # fmt: skip
        if node.name in self.owned:
            if all(self.can_overwrite(n, node) for n in shared):
                return
        elif out._base is None and not shared:
            return
        self.overwritable.discard(node.name)

    def can_overwrite(self, value: str, reader: Node) -> bool:
        """Whether ``reader`` is the only reader of temporary ``value``."""
        if value not in self.overwritable:
            return False
        return [n.name for n in self.graph.consumers(value)] == [reader.name]

    def add(self, node: Node, core: CoreId, t: int, counts: OpCounts) -> None:
        """Add counts of local step t of ``node`` on ``core``."""
        self.acc.add(node.name, core, self.starts[node.name] + t, counts)


Handler = Callable[[Context, Node, Inputs], torch.Tensor]


def _table(ctx: Context, node: Node) -> SynapseTable:
    table = ctx.tables.get(node.name)
    if table is None:
        table = ctx.tables[node.name] = synapse_table(ctx.graph, node, ctx.params)
    return table


def event_synapse(
    ctx: Context, node: Node, weight: torch.Tensor, bias: torch.Tensor | None, x: torch.Tensor,
    dtype: torch.dtype,
) -> torch.Tensor:  # fmt: skip
    """Every step of a synapse op on spikes x, event by event; ACs counted from the events."""
    op = node.op
    assert isinstance(op, Conv2d | Linear)
    split, core = ctx.sites.splitter(node.name), ctx.sites.core(node.name)
    parts = ctx.sites.parts(node.name)
    res = synapse_events(op, weight, bias, x, want_per_output=split is not None,
                         parts=None if parts is None else parts.event_parts)  # fmt: skip
    if split is None:
        for t, events in enumerate(res.events):
            ctx.add(node, core, t, OpCounts(ac=events))
    elif parts is not None:
        assert res.per_output is not None
        parts.event_counts(ctx.acc, ctx.pending, ctx.starts[node.name], res.per_output, True)
    else:
        assert res.per_output is not None
        ac = split.sums(res.per_output, max_value=_fan_in(ctx, node))
        split.add(ctx.acc, node.name, ctx.starts[node.name], x.shape[0], ac=ac)
    return res.out if res.out.dtype == dtype else res.out.to(dtype)


def _event_synapse(ctx: Context, node: Node, x: torch.Tensor) -> torch.Tensor:
    op = node.op
    assert isinstance(op, Conv2d | Linear)
    weight, bias = ctx.params[op.weight], optional(ctx.params, op.bias)
    return event_synapse(ctx, node, weight, bias, x, x.dtype)


def _split_events(ctx: Context, node: Node, x: torch.Tensor, split: Splitter) -> np.ndarray:
    """(T, cores) synaptic events (or effective MACs) of a placed synapse node."""
    op = node.op
    if not isinstance(op, Conv2d):
        return split.sums(events_per_output(op, ctx.params, x), max_value=_fan_in(ctx, node))
    counter = ctx.conv_tiles.get(node.name)
    if counter is None:
        in_shape = ctx.graph.meta(node.inputs[0]).shape
        counter = ConvTileEvents(op, ctx.params[op.weight], in_shape, split)
        ctx.conv_tiles[node.name] = counter
    tiles = counter.tiles(x)
    if split.missing:  # outputs no tile holds count on tile 0: all events less the held ones
        table = _table(ctx, node)
        total = [synapse_step_events(table, x[t], binary=False) for t in range(x.shape[0])]
        tiles[:, 0] += torch.tensor(total, dtype=torch.float64) - tiles.sum(1)
    return split.to_cores(tiles)


def dense_synapse_counts(ctx: Context, node: Node, x: torch.Tensor, spike: bool) -> None:
    """Counts of a synapse op derived from its input tensor (the dense backend's way)."""
    split, core = ctx.sites.splitter(node.name), ctx.sites.core(node.name)
    if split is None:
        for t, counts in enumerate(synapse_step_counts(_table(ctx, node), x, spike)):
            ctx.add(node, core, t, counts)
        return
    steps, start = x.shape[0], ctx.starts[node.name]
    parts = ctx.sites.parts(node.name)
    if parts is not None:
        _dense_parts(ctx, node, x, spike, parts)
        return
    ev = _split_events(ctx, node, x, split)
    if spike:
        split.add(ctx.acc, node.name, start, steps, ac=ev)
    else:
        fan_in = _fan_in(ctx, node)
        dense = np.broadcast_to(split.sizes * fan_in, ev.shape)
        split.add(ctx.acc, node.name, start, steps, mac_dense=dense, mac_effective=ev)


def _dense_parts(ctx: Context, node: Node, x: torch.Tensor, spike: bool,
                 parts: PartCounter) -> None:  # fmt: skip
    """Per-part counts and partial sums of a synapse op of a split group, from x."""
    op = node.op
    assert isinstance(op, Conv2d | Linear)
    weight = ctx.params[op.weight]
    tiles = ctx.conv_tiles.get(node.name)
    if tiles is None and isinstance(op, Conv2d):
        in_shape = ctx.graph.meta(node.inputs[0]).shape
        tiles = ctx.conv_tiles[node.name] = parts.conv_tiles(weight, in_shape)
    parts.dense_counts(ctx.acc, ctx.pending, ctx.starts[node.name], weight, x, spike, tiles)


def _fan_in(ctx: Context, node: Node) -> int:
    op = node.op
    assert isinstance(op, Conv2d | Linear)
    shape = ctx.params[op.weight].shape
    return int(np.prod(shape[1:]))


def _synapse(ctx: Context, node: Node, ins: Inputs) -> torch.Tensor:
    x = ins[0]
    spike = ctx.graph.meta(node.inputs[0]).kind == "spike"
    if ctx.backend == "event" and spike and not ctx.float_reference:
        return _event_synapse(ctx, node, x)
    out = run_node(node, ins, ctx.params)
    ctx.owned.add(node.name)  # a conv's fresh result (viewed with its time axis)
    dense_synapse_counts(ctx, node, x, spike)
    return out


def neuron_counts_of(ctx: Context, node: Node, x: torch.Tensor, s: torch.Tensor) -> None:
    """Counts of every step of a neuron node from its input ``x`` and spikes ``s``."""
    fired = s != 0
    step_counts(ctx, node, (x != 0) | fired, fired)


def step_counts(ctx: Context, node: Node, active: torch.Tensor, fired: torch.Tensor) -> None:
    """Updates and spikes of every step per core, plus the packets the spikes send.

    ``active`` (T, ...) marks neurons with a non-zero input or a spike, ``fired`` the spikes.
    """
    split, core = ctx.sites.splitter(node.name), ctx.sites.core(node.name)
    steps, start = fired.shape[0], ctx.starts[node.name]
    if split is None:
        n_active = active.reshape(steps, -1).sum(1).tolist()
        n_fired = fired.reshape(steps, -1).sum(1).tolist()
        per_step = active[0].numel()
        for t in range(steps):
            counts = OpCounts(
                neuron_updates_active=n_active[t], neuron_updates_inactive=per_step - n_active[t],
                spikes=n_fired[t],
            )  # fmt: skip
            ctx.add(node, core, t, counts)
    else:
        act = split.sums(active)
        split.add(ctx.acc, node.name, start, steps, neuron_updates_active=act,
                  neuron_updates_inactive=split.sizes[None, :] - act,
                  spikes=split.sums(fired))  # fmt: skip
    router = ctx.sites.router(node.name)
    if router is not None:
        router.add(ctx.acc, node.name, start, fired)


def _lif(ctx: Context, node: Node, ins: Inputs) -> torch.Tensor:
    """Step by step with explicit state; the spikes overwrite a temporary input in place.

    Unplaced, each step's counts are summed as it runs (no (T, ...) masks are kept).
    """
    op = node.op
    assert isinstance(op, LIF)
    x = ins[0]
    out = x if ctx.can_overwrite(node.inputs[0], node) else torch.empty_like(x)
    ctx.owned.add(node.name)
    v = initial_membrane(node, ins, ctx.state_in)
    v = None if v is None else v.clone()
    keep = ctx.sites.splitter(node.name) is not None or ctx.sites.router(node.name) is not None
    shape = x.shape if keep else (1, *x.shape[1:])
    active = torch.empty(shape, dtype=torch.bool)
    fired = torch.empty(x.shape, dtype=torch.bool) if keep else None
    scratch = torch.empty(x.shape[1:], dtype=x.dtype)
    sums = []
    driven = fires_only_where_driven(op, v)  # then active = 1[x != 0] already
    for t in range(x.shape[0]):
        k = t if keep else 0
        active[k].copy_(x[t])  # 1[x != 0], before the spikes may overwrite the input
        v = lif_step_into(op, x[t], v, out[t], scratch)
        if fired is not None:
            fired[t].copy_(out[t])
        if not driven:
            torch.logical_or(active[k], out[t], out=active[k])
        if not keep:
            sums.append((int(torch.count_nonzero(active[0])), binary_count(out[t])))
    if fired is not None:
        step_counts(ctx, node, active, fired)
    else:
        core, per_step = ctx.sites.core(node.name), active[0].numel()
        for t, (n_active, n_fired) in enumerate(sums):
            idle = per_step - n_active
            counts = OpCounts(
                neuron_updates_active=n_active, neuron_updates_inactive=idle, spikes=n_fired
            )
            ctx.add(node, core, t, counts)
    assert v is not None
    ctx.membranes[neuron_key(node)] = v
    ctx.state_out[node.name] = v
    return out


def _membrane(ctx: Context, node: Node, ins: Inputs) -> torch.Tensor:
    """V_T of the LIF on the same inputs; computed (and counted) here only without one."""
    op = node.op
    assert isinstance(op, LIFMembrane)
    v = ctx.membranes.get(neuron_key(node))
    if v is None:
        spikes, v = run_lif(op, ins[0], ins[1][0] if len(ins) == 2 else None)
        # These neurons update but their spikes go nowhere: count updates, not spikes.
        neuron_counts_of(ctx, node, ins[0], torch.zeros_like(spikes))
    return v.unsqueeze(0)


def _heaviside(ctx: Context, node: Node, ins: Inputs) -> torch.Tensor:
    out = run_node(node, ins, ctx.params)
    neuron_counts_of(ctx, node, ins[0], out)
    return out


def _count_host(ctx: Context, node: Node, steps: int) -> None:
    if ctx.sites.side(node.name) == "host":
        flops = host_flops(ctx.graph, node)
        if flops:
            for t in range(steps):
                ctx.add(node, None, t, OpCounts(host_flops=flops))


def generic(ctx: Context, node: Node, ins: Inputs) -> torch.Tensor:
    """Interpreter kernel; host FLOPs when the node runs on the host."""
    out = run_node(node, ins, ctx.params)
    _count_host(ctx, node, out.shape[0])
    return out


def _batchnorm(ctx: Context, node: Node, ins: Inputs) -> torch.Tensor:
    """The interpreter's batch norm, written over a temporary input nothing else reads."""
    op = node.op
    assert isinstance(op, BatchNorm)
    out = None
    if ctx.can_overwrite(node.inputs[0], node):
        out = batchnorm_into(op, ins[0], ctx.params)
    if out is None:
        out = run_node(node, ins, ctx.params)
    ctx.owned.add(node.name)
    _count_host(ctx, node, out.shape[0])
    return out


def _add(ctx: Context, node: Node, ins: Inputs) -> torch.Tensor:
    """The interpreter's add, written over a temporary operand of the result's shape and dtype."""
    want, dtype = (node.meta.steps, *node.meta.shape), TORCH_DTYPES[node.meta.dtype]
    for i, (name, x) in enumerate(zip(node.inputs, ins, strict=True)):
        fits = tuple(x.shape) == want and x.dtype == dtype and x.is_contiguous()
        if len(ins) == 2 and fits and ctx.can_overwrite(name, node):
            ctx.owned.add(node.name)
            _count_host(ctx, node, x.shape[0])
            return add_into(ins, i)
    return generic(ctx, node, ins)


HANDLERS: Mapping[type[Op], Handler] = {
    Add: _add,
    BatchNorm: _batchnorm,
    Conv2d: _synapse,
    Linear: _synapse,
    LIF: _lif,
    LIFMembrane: _membrane,
    Heaviside: _heaviside,
}
"""Op type -> handler; types not listed run through ``generic``."""
