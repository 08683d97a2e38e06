"""The executor: run an IR graph as a neuromorphic chip would and count what happens.

``run(graph, inputs, placement=None, backend="dense"|"event", record=(), *, profile=None,
state=None) -> RunResult`` with ``.outputs`` (the interpreter's keys and layout), ``.counts``
(a ``CountTable`` by node, core and global step), ``.per_core``, ``.per_step``,
``.per_core_steps`` (for ``latency``), ``.host_flops``, ``.recorded`` and ``.state`` (final
membranes). Modules: ``run`` (driver), ``nodes`` (handlers by op type), ``counting``
(definitions of every count), ``event`` (event-driven synapse kernels), ``state`` (explicit
LIF state), ``schedule`` (global time steps), ``sites``, ``placed``, ``routing``, ``tiles`` and
``split`` (placement: per-core sums, packets and hops, vectorised over tile grids and steps),
``parts`` (layers split by input channel: events per part core, partial sums to the soma).
"""

from sad_deploy.executor.nodes import BACKENDS, Backend
from sad_deploy.executor.run import RunResult, run
from sad_deploy.executor.state import NeuronState

__all__ = ["BACKENDS", "Backend", "NeuronState", "RunResult", "run"]
