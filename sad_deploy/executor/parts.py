"""Layers split by input channel: per-part synaptic events and the partial sums sent to the soma.

A group split into P parts (``SliceTable.parts``) has, per tile, its soma on ``cores`` and
part k >= 1 on ``part_cores[tile, k - 1]``; part k holds, of every synapse op in ``splits``,
the input channels whose offset inside the op's channel group lies in [b_k, b_k+1) (a
linear's input features). The counting rules:

* Synaptic events (ACs, effective MACs) go to the core of the part holding the event's input
  channel; dense MACs to each part by its share of the fan-in ((b_k+1 - b_k) channels x kernel
  taps per output). Per tile the parts add up to the unsplit count, so a node's totals do not
  depend on the split. An op of the group that is not in ``splits`` stays whole on the soma.
* Spikes go to the part that holds their channel (``tiles.router_dests``); direct
  (synapse-free) inputs to the soma.
* Partial sums: in each step, part k >= 1 sends the soma one graded packet per neuron to which
  it delivered at least one synaptic event in that step (counted in ``ac`` or
  ``mac_effective``); a neuron that got no event from part k's channels costs nothing. Work
  follows events here as everywhere in the executor. The part marks the accumulators that were
  written; it does not test their values, so a sum whose weights cancel exactly is still sent.
  A part on its soma's own core sends nothing, as in the partitioner. The partitioner's traffic
  estimate (``partition.hypergraph``) assumes rate 1: every neuron, part and step. That is the
  upper bound of this count, reached when every neuron gets an event from every part in every
  step.
* One packet per neuron: when a group has several split ops whose outputs have the neurons'
  shape (elementwise glue, e.g. two convs into an Add), a part's packets are the union of the
  neurons its ops reached, counted under the group's last split op. An op whose output has
  another shape is counted per output element, under that op.
* Partial-sum packets are ordinary packets: ``packets`` and the hop fields at the part core,
  ``packets_in`` at the soma core, so energy and latency charge them at the profile's packet
  and hop costs. ``partial_sum_packets`` names the subset. Part accumulators are not neuron
  updates; the soma updates the neuron.

The event backend keeps its per-output event counts per part (``event``). The dense backend
counts a conv's events per (part, tile) with ``split.ConvTileEvents`` (one block of Wd rows
per part, each keeping its own channels) and finds the written accumulators with one conv (or
matmul) per part k >= 1 and step, of the part's binarised input channels with its binarised
weights: the same (event, non-zero synapse) pairs the event backend scatters, so both count
exactly the same. Only booleans of the op's output size per part are kept, for one op at a
time.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from sad_deploy.counts import CountAccumulator
from sad_deploy.executor.event import Parts
from sad_deploy.executor.routing import Geometry
from sad_deploy.executor.split import ConvTileEvents, Splitter
from sad_deploy.ir import Conv2d, Graph, Linear
from sad_deploy.partition import SliceTable

Pending = dict[str, torch.Tensor]
"""Group -> the written accumulators of its split ops so far (T, P - 1, *out), bool."""

_ROUTE_FIELDS = {"intra": "intra_tile_packets", "ew": "hops_ew", "ns": "hops_ns",
                 "cross": "chip_crossings"}  # fmt: skip


def part_hits(op: Conv2d | Linear, weight: torch.Tensor, x_t: torch.Tensor,
              lo: int, hi: int) -> torch.Tensor:  # fmt: skip
    """Events from input-channel offsets [lo, hi) reaching each output of one step (float32).

    A conv (or matmul) of the binarised input channels with the binarised weights; every
    count is at most the fan-in (< 2**24), so it is exact.
    """
    w = (weight[:, lo:hi] != 0).to(torch.float32)
    if isinstance(op, Linear):
        return F.linear((x_t[..., lo:hi] != 0).to(torch.float32), w)
    per = weight.shape[1]
    chans = (torch.arange(op.groups)[:, None] * per + torch.arange(lo, hi)[None, :]).reshape(-1)
    nz = (x_t.index_select(1, chans) != 0).to(torch.float32)
    return F.conv2d(nz, w, None, op.stride, op.padding, op.dilation, op.groups)


class PartCounter:
    """Per-part counts of one synapse op of a split group (see the module docstring)."""

    def __init__(self, graph: Graph, node: str, table: SliceTable, split: Splitter,
                 geo: Geometry, last: bool = True, merged: bool = False) -> None:  # fmt: skip
        op = graph.node(node).op
        assert isinstance(op, Conv2d | Linear)
        self.op, self.node, self.group, self.split = op, node, table.group, split
        self.last, self.merged = last, merged
        self.n_parts = table.parts
        shape = graph.params[op.weight].shape
        per = int(shape[1])
        self.bounds = tuple(int(b) for b in dict(table.splits)[node])
        n_in = graph.meta(graph.node(node).inputs[0]).shape[1 if isinstance(op, Conv2d) else -1]
        offset = np.arange(n_in) % per
        part = np.searchsorted(np.asarray(self.bounds), offset, side="right") - 1
        self.channel_part = torch.from_numpy(part.astype(np.int64))
        self.fan_in = np.diff(self.bounds) * int(np.prod(shape[2:]))
        cores = np.concatenate([table.cores[None, :], table.part_cores.T])  # (P, tiles)
        used = split.per_tile > 0
        self.cores = np.unique(cores[:, used])
        local = np.minimum(np.searchsorted(self.cores, cores), len(self.cores) - 1)
        self.local = torch.from_numpy(np.where(used[None, :], local, 0).reshape(-1))
        dense = np.bincount(
            self.local.numpy(),
            minlength=len(self.cores),
            weights=(self.fan_in[:, None] * split.per_tile[None, :]).reshape(-1),
        )
        self.dense = np.rint(dense).astype(np.int64)
        send = used[None, :] & (cores[1:] != cores[:1])  # (P - 1, tiles): a core of its own
        self.pairs = np.flatnonzero(send.reshape(-1))
        src = cores[1:].reshape(-1)[self.pairs]
        dst = np.tile(cores[0], self.n_parts - 1)[self.pairs]
        self.src, self.dst = np.searchsorted(self.cores, src), np.searchsorted(self.cores, dst)
        costs = geo.costs(src, dst) if len(src) else {k: np.zeros(0) for k in _ROUTE_FIELDS}
        self.weights = {k: costs[k].astype(np.float64) for k in _ROUTE_FIELDS}

    @property
    def event_parts(self) -> Parts:
        """What the event kernels need to keep per-output events per part."""
        return self.channel_part, self.n_parts

    def conv_tiles(self, weight: torch.Tensor, in_shape: tuple[int, ...]) -> ConvTileEvents:
        """The per-(part, tile) event counter of a conv (``split.ConvTileEvents``)."""
        assert isinstance(self.op, Conv2d)
        return ConvTileEvents(self.op, weight, in_shape, self.split, self.channel_part,
                              self.n_parts)  # fmt: skip

    def _tiles(self, per: torch.Tensor, max_value: int) -> torch.Tensor:
        """(T, parts, tiles) sums of per-element counts per (T, parts, ...)."""
        steps, parts = per.shape[:2]
        return self.split.tile_sums(per.flatten(0, 1), max_value).reshape(steps, parts, -1)

    def _cells(self, acc: CountAccumulator, start: int, steps: int,
               **values: np.ndarray) -> None:  # fmt: skip
        n = len(self.cores)
        at = np.repeat(start + np.arange(steps), n)
        acc.add_block(self.node, np.tile(self.cores, steps), at,
                      **{k: v.reshape(-1) for k, v in values.items()})  # fmt: skip

    def add_events(self, acc: CountAccumulator, start: int, tiles: torch.Tensor,
                   spike: bool) -> None:  # fmt: skip
        """Add ACs (spike input) or MACs from (T, parts, tiles) event counts."""
        steps = tiles.shape[0]
        out = torch.zeros(steps, len(self.cores), dtype=torch.float64)
        out.index_add_(1, self.local, tiles.reshape(steps, -1).to(torch.float64))
        events = np.rint(out.numpy()).astype(np.int64)
        if spike:
            self._cells(acc, start, steps, ac=events)
        else:
            dense = np.broadcast_to(self.dense, events.shape)
            self._cells(acc, start, steps, mac_dense=dense, mac_effective=events)

    def event_counts(self, acc: CountAccumulator, pending: Pending, start: int,
                     per: torch.Tensor, spike: bool) -> None:  # fmt: skip
        """Events and partial sums from the event kernels' per-part counts (T, parts, ...)."""
        fan_in = int(self.fan_in.sum())
        self.add_events(acc, start, self._tiles(per, fan_in), spike)
        self.send(acc, pending, start, per[:, 1:] > 0)

    def dense_counts(self, acc: CountAccumulator, pending: Pending, start: int,
                     weight: torch.Tensor, x: torch.Tensor, spike: bool,
                     tiles: ConvTileEvents | None) -> None:  # fmt: skip
        """Events and partial sums derived from the input tensor x (T, ...)."""
        ranges = list(zip(self.bounds[:-1], self.bounds[1:], strict=True))

        def hits(t: int, part: int) -> torch.Tensor:
            return part_hits(self.op, weight, x[t], *ranges[part])

        steps = range(x.shape[0])
        if tiles is None or self.split.missing:  # events per output, summed over the tiles
            per = torch.stack(
                [torch.stack([hits(t, k) for k in range(self.n_parts)]) for t in steps]
            )
            written = per[:, 1:] > 0
            counts = self._tiles(per, int(self.fan_in.sum()))
        else:  # events per tile from the factored counter, the written outputs as booleans
            written = torch.stack(
                [torch.stack([hits(t, k) > 0 for k in range(1, self.n_parts)]) for t in steps]
            )
            counts = tiles.tiles(x)
        self.add_events(acc, start, counts, spike)
        self.send(acc, pending, start, written)

    def send(self, acc: CountAccumulator, pending: Pending, start: int,
             written: torch.Tensor) -> None:  # fmt: skip
        """Partial-sum packets of written accumulators (T, P - 1, ...), merged per group."""
        if self.merged:
            prev = pending.pop(self.group, None)
            written = written if prev is None else prev | written
            if not self.last:
                pending[self.group] = written
                return
        steps = written.shape[0]
        if not len(self.pairs):
            return
        sums = self._tiles(written, 1).reshape(steps, -1)[:, torch.from_numpy(self.pairs)]
        k = sums.numpy()
        n = len(self.cores)
        rows = np.arange(steps)[:, None] * n

        def by(local: np.ndarray, w: np.ndarray | None) -> np.ndarray:
            vals = k if w is None else k * w[None, :]
            got = np.bincount((rows + local[None, :]).reshape(-1), weights=vals.reshape(-1),
                              minlength=steps * n)  # fmt: skip
            return np.rint(got).astype(np.int64)

        sent = by(self.src, None)
        fields = {name: by(self.src, self.weights[key]) for key, name in _ROUTE_FIELDS.items()}
        self._cells(acc, start, steps, packets=sent, partial_sum_packets=sent,
                    packets_in=by(self.dst, None), **fields)  # fmt: skip
