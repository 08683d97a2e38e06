"""Partitioning: neuron groups -> slices -> cores -> chips -> mesh positions.

``partition(graph, profile, rates=None, strategy="optimized"|"sequential") -> Placement``.

* Neuron groups (``groups``): one per LIF/Heaviside node, neurons = elements of its per-step
  tensor (batch included, time multiplexed), with the synapse ops and linear glue folded into
  their dendrites; host-fed groups run on the host when the chip has no graded spikes.
* Slices (``split``): regular (N, C, H, W) tiles per group, each within every per-core limit
  (neurons, synapse memory with or without conv weight sharing, fan-in axons, fan-out edges,
  destination cores), screened with separable upper bounds (``resources``). On chips with
  graded spikes a tile can be split by input channels over several cores whose partial sums
  go to the soma core (when one neuron's fan-in or synapses exceed a core, to spare the
  producers' fan-out, or to fill memory-bound cores); the extra cores and the partial-sum
  packets are counted, and every partial sum must fit the graded payload (``width``).
* Reads (``reads``): exact per-axis read sets (a dilated kernel reads 9 positions, not its
  hull), used for fan-out edges and traffic.
* Cores (``pack``): locality order; a fan-out-bound slice rides on a core of a layer with
  fan-out to spare (complementary pairs), small slices share consecutive cores.
* Chips, mesh (``place``, ``refine``): a (lambda-1) hypergraph chip partition (Mt-KaHyPar,
  else METIS), serpentine mesh order and swap refinement; traffic (``hypergraph``) uses
  ``rates`` (spikes per neuron per step of each neuron node), 0.1 where a group has none.
* ``bound.lower_bound``: cores any valid mapping needs (neurons, memory, fan-out edges).
* ``check.check_placement``: an independent checker that enumerates connections per neuron.
"""

from sad_deploy.partition.groups import GroupSet, NeuronGroup, Term, find_groups
from sad_deploy.partition.mapper import DEFAULT_RATE, STRATEGIES, check_fits, partition
from sad_deploy.partition.placement import CorePositions, Placement, SliceTable, Traffic

__all__ = [
    "DEFAULT_RATE",
    "STRATEGIES",
    "CorePositions",
    "GroupSet",
    "NeuronGroup",
    "Placement",
    "SliceTable",
    "Term",
    "Traffic",
    "check_fits",
    "find_groups",
    "partition",
]
