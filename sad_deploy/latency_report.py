"""What the latency model reports: per-step times and the whole plan's latency."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from sad_deploy.counts import plain
from sad_deploy.energy import FieldUse


@dataclass(frozen=True, slots=True)
class StepTime:
    """One time step: the busy parts, the synchronisation wait and the slowest core."""

    compute_ns: float
    network_ns: float
    sync_ns: float
    critical_core: int | None
    """Core with the longest compute time (lowest id on ties); None when nothing ran."""

    @property
    def total_ns(self) -> float:
        """Step length: compute + network + sync."""
        return self.compute_ns + self.network_ns + self.sync_ns


@dataclass(frozen=True, slots=True)
class LatencyReport:
    """Latency of one plan on a profile, per step and overall, with the critical core."""

    profile: str
    mode: str
    total_s: float
    """Sum of the step times, plus host time when it is known."""
    per_step_s: tuple[float, ...]
    steps: tuple[StepTime, ...]
    critical_core: int | None
    """Core critical in the most steps (ties: largest total compute time, then lowest id)."""
    core_compute_s: Mapping[int, float]
    breakdown_s: Mapping[str, float | None]
    """compute, network, barrier (all synchronisation waits) and host (None = unknown)."""
    host_ops: float
    tiles_used: int
    chips_used: int
    fields_used: tuple[FieldUse, ...]
    notes: tuple[str, ...]
    excluded: tuple[str, ...] = ()
    """Events whose time is left out because the profile's value is null (total: lower bound)."""

    @property
    def host_s(self) -> float | None:
        """Host time, or None when the profile gives no host speed."""
        return self.breakdown_s["host"]

    @property
    def critical_core_per_step(self) -> tuple[int | None, ...]:
        """The critical core of each step."""
        return tuple(s.critical_core for s in self.steps)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form for the report layer."""
        return dict(plain(self))
