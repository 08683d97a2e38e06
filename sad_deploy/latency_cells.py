"""The latency model's per-cell arithmetic: every (core, step) cell's compute and network time.

Vectorised over the cells that hold counts (`counts.CoreSteps`), in the order of the sums in
`latency`'s docstring, so a report equals the one the per-OpCounts loop gave, bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from types import MappingProxyType
from typing import Final

import numpy as np

from sad_deploy.counts import OpCounts
from sad_deploy.counts.core_steps import CoreSteps
from sad_deploy.energy import MAC_RULES, Ledger, MacSite
from sad_deploy.errors import ExecutionError
from sad_deploy.latency_clock import Clock
from sad_deploy.latency_report import StepTime

NS: Final = 1e-9

_COMPUTE: Final = (
    ("synop", "ac"),
    ("spike_out", "spikes"),
    ("packet_out", "packets"),
    ("packet_in", "packets_in"),
)
_NETWORK: Final = (
    ("spike_within_tile", "intra_tile_packets"),
    ("hop_east_west", "hops_ew"),
    ("hop_north_south", "hops_ns"),
    ("hop_chip", "chip_crossings"),
)
_NEURON_TIME: Final[Mapping[str, Callable[..., np.ndarray]]] = MappingProxyType(
    {  # (active, inactive counts per cell, t_active, t_inactive) -> ns per cell
        "serial": lambda a, i, ta, ti: a * ta + i * ti,
        "parallel": lambda a, i, ta, ti: np.maximum(
            np.where(a > 0, ta, 0.0), np.where(i > 0, ti, 0.0)
        ),
    }
)


def cells_of(per_core_steps: Mapping[int, Sequence[OpCounts]] | CoreSteps) -> CoreSteps:
    """The cells of the latency input, checked: equal row lengths, packets sent = received."""
    if isinstance(per_core_steps, CoreSteps):
        cells = per_core_steps
    else:
        lengths = {len(row) for row in per_core_steps.values()}
        if len(lengths) > 1:
            raise ExecutionError(
                f"per-core step counts have different lengths {sorted(lengths)}; every core "
                "needs one OpCounts per global time step (zeros when idle)"
            )
        cells = CoreSteps.of_rows(per_core_steps)
    sent, got = int(cells.column("packets").sum()), int(cells.column("packets_in").sum())
    if sent != got:
        raise ExecutionError(
            f"per-core counts send {sent} packets but receive {got}; count packets at the "
            "source core and packets_in at the destination core"
        )
    return cells


def unit_costs(led: Ledger, total: OpCounts, site: MacSite) -> dict[str, float]:
    """Per-event latency in ns of every event that occurs (events with zero count: 0)."""
    rule = MAC_RULES[site]
    needed = {e: float(getattr(total, f)) for e, f in (*_COMPUTE, *_NETWORK)}
    needed[rule.event] = needed.get(rule.event, 0.0) + rule.on_core(total)
    needed["neuron_update_active"] = float(total.neuron_updates_active)
    needed["neuron_update_inactive"] = float(total.neuron_updates_inactive)
    network = {e for e, _ in _NETWORK}
    return {
        e: led.value(f"latency.{e}_ns", n, "network" if e in network else "compute", e)
        if n
        else 0.0
        for e, n in needed.items()
    }


def _cell_times(
    cells: CoreSteps, t: Mapping[str, float], site: MacSite, neuron: str
) -> tuple[np.ndarray, np.ndarray]:
    """(compute, network) ns of every cell, in the order of the module docstring's sums.

    One count column at a time, in its narrow type, and absent ones skipped (adding 0.0 is
    exact): an official run has ~4e7 cells, and all 16 fields as int64 took ~5 GB at once.
    """
    a, i = cells.cols.column("neuron_updates_active"), cells.cols.column("neuron_updates_inactive")
    compute = _NEURON_TIME[neuron](a, i, t["neuron_update_active"], t["neuron_update_inactive"])
    compute += _weighted(cells, t, _COMPUTE)  # in place: the same rounding as compute + w
    rule = MAC_RULES[site]
    if rule.core_field is not None and rule.core_field in cells.cols.fields:
        compute += cells.cols.column(rule.core_field) * t[rule.event]
    return compute, _weighted(cells, t, _NETWORK)


def _weighted(
    cells: CoreSteps, t: Mapping[str, float], terms: Sequence[tuple[str, str]]
) -> np.ndarray:
    out = np.zeros(cells.cols.n, dtype=np.float64)
    for e, f in terms:
        if f in cells.cols.fields:
            out += cells.cols.column(f) * t[e]
    return out


def step_times(
    cells: CoreSteps,
    unit: Mapping[str, float] | None,
    site: MacSite,
    neuron: str,
    clock: Clock,
) -> tuple[list[StepTime], dict[int, float]]:
    """Step times and per-core compute totals (s); unknown busy time leaves only the clock.

    The critical core of a step is the busiest, the lowest id among equals; idle cores count 0.
    """
    ids = cells.cores.tolist()
    per_core = np.zeros(len(ids), dtype=np.float64)
    if unit is None:
        idle = StepTime(0.0, 0.0, max(clock.fixed_ns, clock.floor_ns), None)
        return [idle] * cells.n_steps, dict.fromkeys(ids, 0.0)
    compute, network = _cell_times(cells, unit, site, neuron)
    order = np.argsort(cells.step, kind="stable")
    bounds = np.searchsorted(cells.step[order], np.arange(cells.n_steps + 1))
    steps = []
    for s in range(cells.n_steps):
        at = order[bounds[s] : bounds[s + 1]]
        comp = np.zeros(len(ids), dtype=np.float64)
        comp[cells.core_index[at]] = compute[at]
        per_core += comp * NS  # step by step, as the per-core sums are defined
        crit = int(np.argmax(comp)) if len(ids) else 0
        busy = float(comp[crit]) if len(ids) else 0.0
        net = float(network[at].max(initial=0.0))
        sync = max(clock.fixed_ns, clock.floor_ns - busy - net)
        steps.append(StepTime(busy, net, sync, ids[crit] if busy > 0 else None))
    return steps, dict(zip(ids, per_core.tolist(), strict=True))
