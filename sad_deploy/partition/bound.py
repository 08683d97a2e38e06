"""The core lower bound: cores that every valid mapping of the on-core groups needs.

Each core holds at most ``neurons``, ``syn_bits``, ``fanout`` of its limits, and these are
sums over what the core holds, so for any valid mapping onto K cores and each resource r,
K >= (total of r that the mapping must spend) / (limit of r). The bound is the largest of:

* neurons: every neuron of an on-core group sits on exactly one core;
* synapse memory: at least the synapses of the unsplit tiling with one tile per image (an
  input-channel split only adds partial-sum synapses; finer tiles repeat shared weights);
* fan-out edges: a neuron that some on-core group reads spikes through at least one edge of
  its own core (the checker counts one per (neuron, destination core), its own core
  included). The neurons read along one path form an exact product of per-axis read sets
  (``reads.path_masks`` of a single tile covering the reader), so the most that any one
  path reads of a producer is a subset of its read neurons: sum over producers / fanout.

What the bound leaves out is not forced: a producer whose consumers' fine tiles use up its
fan-out edges needs more cores of its own only if those cores cannot hold anything else;
the packer puts such slices on memory-bound cores with fan-out to spare (``pack``), so
charging them here would make the bound exceed real mappings.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping

import numpy as np

from sad_deploy.ir import Graph
from sad_deploy.partition.groups import NeuronGroup
from sad_deploy.partition.reads import Split, path_masks
from sad_deploy.partition.resources import group_resources
from sad_deploy.partition.split import SplitContext


def read_neurons(
    graph: Graph, groups: Mapping[str, NeuronGroup], on_core: Collection[str]
) -> dict[str, int]:
    """Per on-core producer, a lower bound on its neurons that some on-core group reads."""
    out: dict[str, int] = {}
    for name in on_core:
        reader = groups[name]
        for term in reader.terms:
            if term.kind != "core" or term.value not in on_core:
                continue
            src = groups[term.value].view
            masks = path_masks(graph, term, reader.view, reader.view, Split())
            counts = [int(m[:, : src[a]].any(axis=0).sum()) for a, m in enumerate(masks)]
            out[term.value] = max(out.get(term.value, 0), math.prod(counts))
    return out


def lower_bound(
    graph: Graph, groups: Mapping[str, NeuronGroup], on_core: Collection[str], ctx: SplitContext
) -> int:
    """max over neurons, synapse memory and fan-out edges of need / per-core limit."""
    if not on_core:
        return 0
    lim = ctx.limits
    neurons = sum(groups[n].neurons for n in on_core)
    bits = 0.0
    for name in on_core:
        g = groups[name]
        whole = (1, g.view[1], g.view[2], g.view[3])
        bits += group_resources(graph, g, whole, ctx.bits, ctx.sharing).syn_bits.total()
    need = [(neurons, lim.neurons), (bits, lim.syn_bits)]
    if math.isfinite(lim.fanout):
        need.append((float(sum(read_neurons(graph, groups, on_core).values())), lim.fanout))
    return max([1] + [math.ceil(v / c) for v, c in need if np.isfinite(c) and c > 0])
