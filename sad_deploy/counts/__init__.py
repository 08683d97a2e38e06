"""Operation counts: the contract between the executor and the energy and latency models.

`OpCounts` is a frozen, summable record of what happened (tinygrad's `Estimates`): the executor
produces one per (node, core, time step); `energy` and `latency` are pure functions of them and a
hardware profile. Every field is a non-negative int; its exact meaning is part of the contract:

- `ac`: synaptic events delivered by synapse ops whose input is a spike tensor: for each spike,
  one per synapse it actually reaches (exact at padded borders and strides). Attributed to the
  core that holds the reached synapses (the destination core; in a layer split by input
  channel, the core of the part holding the spike's channel).
- `mac_dense`: dense connections of synapse ops whose input is real-valued: every (input,
  weight) product of the op, zero inputs included (the FLOP count of an ANN layer). Per core,
  the connections the core holds (in a layer split by input channel, each part's channels).
- `mac_effective`: those of `mac_dense` whose input is non-zero (NeuroBench's effective MACs);
  always `<= mac_dense`. A graded-spike chip sends only these as events.
- `neuron_updates_active`: neuron updates in a step where the neuron received input or spiked.
- `neuron_updates_inactive`: neuron updates of idle neurons (leak only). Active + inactive =
  neurons x steps for every neuron op that is evaluated every step.
- `spikes`: spikes emitted by neuron ops (one per neuron per step it fires). Attributed to the
  core holding the neuron.
- `packets`: spike packets sent: one per (emitted spike, destination core holding synapses it
  reaches), the source core itself included. Attributed to the source core.
- `packets_in`: spike packets received, attributed to the destination core; over a whole run
  `sum(packets_in) == sum(packets)` (each packet is sent once and received once).
- `intra_tile_packets`: the subset of `packets` whose destination core is on the source's tile
  (same core included); these pay `spike_within_tile` instead of hops. Source core.
- `hops_ew`, `hops_ns`: tile hops east-west and north-south summed over the other packets,
  dimension-order routed (`HardwareProfile.tile_hops`), on every chip the packet crosses.
  Source core.
- `chip_crossings`: chip-to-chip link crossings summed over packets (`chip_hops`). Source core.
- `partial_sum_packets`: the subset of `packets` that carry partial sums of a layer split by
  input channel: one per (neuron, part > 0, step) whose part delivered at least one synaptic
  event to the neuron, sent from the part's core to the soma's (none where they share a core).
  Their `packets_in`, tile hops and chip crossings are in those fields, so energy and latency
  charge them at the profile's per-packet and per-hop costs. Part core, under the synapse op.
- `host_flops`: MAC-equivalent work of host ops (lift-splat, softmax, trajectory cost), one
  per multiply-accumulate or other arithmetic operation.
- `host_bytes_in`, `host_bytes_out`: bytes crossing the host/core boundary into the cores
  (host -> core) and out of them (core -> host).

`CountTable` holds counts keyed by (node name, core id, time step), where core id is the
system-wide core index of the profile (chip-major, `HardwareProfile.split_core`) or `HOST`
(None) for work on the host, and time step is the global step index from 0.
"""

from sad_deploy.counts.ops import FIELD_NAMES, HOST, ZERO, CellKey, CoreId, OpCounts, plain
from sad_deploy.counts.table import CountAccumulator, CountTable

__all__ = [
    "FIELD_NAMES",
    "HOST",
    "ZERO",
    "CellKey",
    "CoreId",
    "CountAccumulator",
    "CountTable",
    "OpCounts",
    "plain",
]
