"""Latency per plan: a barrier-synchronised time-step model (hardware_facts section 5.1).

For each global time step s, with per-core counts c = counts[core][s]:

    compute(c) = neuron time + (ac + MACs on cores) * synop + spikes * spike_out
                 + packets * packet_out + packets_in * packet_in
        neuron time = active * t_active + inactive * t_inactive        (serial cores, default)
                    = max(t_active if any active, t_inactive if any)   (parallel cores)
    network(c) = intra_tile_packets * spike_within_tile + hops_ew * hop_east_west
                 + hops_ns * hop_north_south + chip_crossings * hop_chip
    t_step     = max_c compute(c) + max_c network(c) + sync

Packets and hops include the partial sums of layers split by input channel (``executor.parts``);
``partial_sum_packets`` is a subset of ``packets`` and adds no time of its own.

Network is a drain model: the packets a core sends leave one after another, each taking its full
route time (no pipelining, no contention between sources), and the slowest source core bounds
the step. Per-core sums cannot give the longest single packet, so this is an upper bound.

Sync depends on `timestep.mode` (`latency_clock.CLOCKS`): barrier mode adds `barrier_ns(tiles_used)`
plus `multichip_barrier_ns(chips_used)` when chips_used > 1, and waits for
`realtime_step_ns` if the profile throttles; fixed_tick mode waits until the tick ends (a
busy part longer than the tick overruns it, noted); async mode has no step and is refused.

Core ids are system-wide ints (chip-major, `HardwareProfile.split_core`); `tiles_used` is the
largest number of tiles used on one chip (what one on-chip barrier spans). Host work (host_flops
plus MACs the profile runs on the host) takes `latency.mac_ns` each; with no such value the host
time is reported as unknown (None), outside `total_s`.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Final, Protocol, overload, runtime_checkable

from sad_deploy.counts import OpCounts
from sad_deploy.counts.core_steps import CoreSteps
from sad_deploy.energy import (
    MAC_RULES,
    FieldUse,
    Ledger,
    MacSite,
    Unknown,
    cost_field,
    mac_site,
)
from sad_deploy.errors import PartitionError, ProfileError
from sad_deploy.hwprofile import HardwareProfile
from sad_deploy.latency_cells import NS, cells_of, step_times, unit_costs
from sad_deploy.latency_clock import CLOCKS, Clock
from sad_deploy.latency_report import LatencyReport, StepTime

PARTS: Final = ("compute", "network", "barrier", "host")


def _chip_use(
    profile: HardwareProfile, cores: Sequence[int], tiles_used: int | None, chips_used: int | None
) -> tuple[int, int]:
    """(tiles, chips) used: derived from the core ids, checked against what the caller says."""
    if profile.is_unconstrained:  # one abstract core: no tiles or chips to span
        return (tiles_used or 1, chips_used or 1)
    tiles_on: dict[int, set[int]] = {}
    for core in cores:
        chip, local = profile.split_core(core)
        tiles_on.setdefault(chip, set()).add(profile.core_tile(local))
    tiles = max((len(t) for t in tiles_on.values()), default=1)
    chips = max(len(tiles_on), 1)
    for name, given, seen in (("tiles_used", tiles_used, tiles), ("chips_used", chips_used, chips)):
        if given is not None and given < seen:
            raise PartitionError(
                f"{profile.name}: {name}={given} but the counted cores span {seen}; "
                "pass the placement's real figure (tiles_used = most tiles on one chip)"
            )
    return (
        tiles if tiles_used is None else tiles_used,
        chips if chips_used is None else chips_used,
    )


def _host_time(
    led: Ledger, profile: HardwareProfile, ops: float, fallback: HardwareProfile | None
) -> tuple[float | None, list[str]]:
    if not ops:
        return 0.0, []
    try:
        cost_field(profile, "latency.mac_ns", fallback)
    except ProfileError:
        return None, [f"host: {ops:g} host ops not timed (latency.mac_ns is null)"]
    return ops * led.value("latency.mac_ns", ops, "host", "host ops") * NS, []


def estimate_steps(
    per_core_steps: Mapping[int, Sequence[OpCounts]] | CoreSteps,
    profile: HardwareProfile,
    *,
    tiles_used: int | None = None,
    chips_used: int | None = None,
    host_flops: float = 0,
    site: MacSite | None = None,
    fallback: HardwareProfile | None = None,
    unknown: Unknown = "raise",
) -> LatencyReport:
    """Latency of one plan from per-core, per-step counts (see the module docstring).

    ``unknown="exclude"`` leaves out the time of events whose per-event latency is null and
    lists them in `excluded` (the total is then a lower bound), instead of raising.
    """
    site = site or mac_site(profile)
    cells = cells_of(per_core_steps)
    n_steps = cells.n_steps
    tiles, chips = _chip_use(profile, cells.cores.tolist(), tiles_used, chips_used)
    led, events = (Ledger(profile, PARTS, fallback, unknown) for _ in range(2))
    clock, uses = CLOCKS[profile.timestep.mode](profile, led, tiles, chips, n_steps)
    total = cells.total()
    notes: list[str] = []
    unit: dict[str, float] | None = None
    try:
        unit = unit_costs(events, total, site)
    except ProfileError as err:
        if clock.needs_busy:
            raise
        notes.append(f"busy time unknown ({err}): each step is one tick, overruns not checked")
    neuron = profile.core.neuron_update or "serial"
    steps, per_core = step_times(cells, unit, site, neuron, clock)
    host_ops = host_flops + total.host_flops + MAC_RULES[site].on_host(total)
    host_s, host_notes = _host_time(led, profile, host_ops, fallback)
    notes += host_notes + _overruns(profile, steps, clock)
    uses += [*led.used, *events.used] if unit is not None else led.used
    parts = _Parts(profile, tiles, chips, host_ops, host_s, unit is not None)
    return _report(parts, steps, per_core, uses, notes, led.excluded + events.excluded)


def _overruns(profile: HardwareProfile, steps: list[StepTime], clock: Clock) -> list[str]:
    late = sum(1 for s in steps if clock.floor_ns and s.compute_ns + s.network_ns > clock.floor_ns)
    if not late:
        return []
    what = "tick" if profile.timestep.mode == "fixed_tick" else "real-time step"
    return [f"{late} of {len(steps)} steps overrun the {clock.floor_ns:g} ns {what}"]


@dataclass(frozen=True, slots=True)
class _Parts:
    """What `_report` needs besides the steps."""

    profile: HardwareProfile
    tiles: int
    chips: int
    host_ops: float
    host_s: float | None
    busy_known: bool


def _report(
    parts: _Parts,
    steps: list[StepTime],
    per_core: dict[int, float],
    uses: list[FieldUse],
    notes: list[str],
    excluded: tuple[str, ...],
) -> LatencyReport:
    wins = Counter(s.critical_core for s in steps if s.critical_core is not None)
    critical = max(wins, key=lambda k: (wins[k], per_core[k], -k)) if wins else None
    per_step = tuple(s.total_ns * NS for s in steps)
    known = parts.busy_known
    breakdown: dict[str, float | None] = {
        "compute": sum(s.compute_ns for s in steps) * NS if known else None,
        "network": sum(s.network_ns for s in steps) * NS if known else None,
        "barrier": sum(s.sync_ns for s in steps) * NS if known else None,
        "host": parts.host_s,
    }
    return LatencyReport(
        profile=parts.profile.name,
        mode=parts.profile.timestep.mode,
        total_s=sum(per_step) + (parts.host_s or 0.0),
        per_step_s=per_step,
        steps=tuple(steps),
        critical_core=critical,
        core_compute_s=MappingProxyType(dict(sorted(per_core.items()))),
        breakdown_s=MappingProxyType(breakdown),
        host_ops=parts.host_ops,
        tiles_used=parts.tiles,
        chips_used=parts.chips,
        fields_used=tuple(uses),
        notes=tuple(notes),
        excluded=excluded,
    )


# ---- adapter for executor results and placements ----------------------------------------------


class StepCounts(Protocol):
    """What latency needs from a run result: core id -> one OpCounts per global time step."""

    @property
    def per_core_steps(self) -> Mapping[int, Sequence[OpCounts]]: ...


@runtime_checkable
class CellWork(Protocol):
    """Optional: a run result that also gives its per-core steps as arrays (faster)."""

    @property
    def core_steps(self) -> CoreSteps: ...


@runtime_checkable
class HostWork(Protocol):
    """Optional: a run result that also reports its host work."""

    @property
    def host_flops(self) -> float: ...


class ChipUse(Protocol):
    """What latency needs from a placement."""

    @property
    def tiles_used(self) -> int: ...

    @property
    def chips_used(self) -> int: ...


def estimate_run(
    result: StepCounts,
    placement: ChipUse,
    profile: HardwareProfile,
    *,
    host_flops: float | None = None,
    fallback: HardwareProfile | None = None,
    unknown: Unknown = "raise",
) -> LatencyReport:
    """`estimate_steps` on a run result and its placement (host_flops: given, or the result's)."""
    if host_flops is None:
        host_flops = result.host_flops if isinstance(result, HostWork) else 0
    return estimate_steps(
        result.core_steps if isinstance(result, CellWork) else result.per_core_steps,
        profile,
        tiles_used=placement.tiles_used,
        chips_used=placement.chips_used,
        host_flops=host_flops,
        fallback=fallback,
        unknown=unknown,
    )


@overload
def estimate(
    per_core_steps: Mapping[int, Sequence[OpCounts]],
    profile: HardwareProfile,
    /,
    *,
    tiles_used: int | None = None,
    chips_used: int | None = None,
    host_flops: float = 0,
) -> LatencyReport: ...


@overload
def estimate(
    result: StepCounts,
    placement: ChipUse,
    profile: HardwareProfile,
    /,
    *,
    host_flops: float | None = None,
) -> LatencyReport: ...


def estimate(
    first: object,
    second: object,
    third: HardwareProfile | None = None,
    /,
    *,
    tiles_used: int | None = None,
    chips_used: int | None = None,
    host_flops: float | None = None,
) -> LatencyReport:
    """`estimate(per_core_steps, profile, ...)` or `estimate(result, placement, profile)`."""
    if isinstance(second, HardwareProfile) and third is None:
        rows: Mapping[int, Sequence[OpCounts]] = first  # type: ignore[assignment]
        return estimate_steps(
            rows, second, tiles_used=tiles_used, chips_used=chips_used, host_flops=host_flops or 0
        )
    if third is None or tiles_used is not None or chips_used is not None:
        raise TypeError(
            "latency.estimate takes (per_core_steps, profile, *, tiles_used, chips_used) or "
            "(result, placement, profile)"
        )
    return estimate_run(first, second, third, host_flops=host_flops)  # type: ignore[arg-type]
