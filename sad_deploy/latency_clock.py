"""How a time step ends in the latency model: a barrier, a fixed tick, or no global step.

`CLOCKS` maps `timestep.mode` to a function (profile, ledger, tiles, chips, steps) -> (Clock,
the profile values it used); `sad_deploy.latency` adds the clock to each step's busy time.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Final

from sad_deploy.energy import FieldUse, Ledger
from sad_deploy.errors import ProfileError
from sad_deploy.hwprofile import Barrier, HardwareProfile

_TRUST: Final = ("est", "derived", "vendor", "sim", "meas", "spec")


@dataclass(frozen=True, slots=True)
class Clock:
    """How a step ends: sync = max(fixed_ns, floor_ns - busy)."""

    fixed_ns: float
    floor_ns: float
    needs_busy: bool = True
    """False when the step length does not depend on the busy time (a fixed tick)."""


def _barrier_use(path: str, model: Barrier, value: float, count: float) -> FieldUse:
    kinds = {p.ns.kind for p in model.points}
    kind = next((k for k in _TRUST if k in kinds), None)
    srcs = ",".join(sorted({p.ns.src for p in model.points if p.ns.src}))
    return FieldUse(path, value, kind, srcs or None, None, count, "barrier")


def _barrier_clock(
    profile: HardwareProfile, led: Ledger, tiles: int, chips: int, steps: int
) -> tuple[Clock, list[FieldUse]]:
    lat = profile.latency
    on_chip = profile.barrier_ns(tiles)
    uses = [_barrier_use("latency.barrier", lat.barrier, on_chip, steps)] if lat.barrier else []
    multi = profile.multichip_barrier_ns(chips)
    if chips > 1 and lat.barrier_multichip is not None:
        uses.append(_barrier_use("latency.barrier_multichip", lat.barrier_multichip, multi, steps))
    floor = 0.0
    if profile.timestep.realtime_step_ns is not None:
        floor = led.value("timestep.realtime_step_ns", steps, "barrier", "throttled steps")
    return Clock(on_chip + multi, floor), uses


def _tick_clock(
    profile: HardwareProfile, led: Ledger, tiles: int, chips: int, steps: int
) -> tuple[Clock, list[FieldUse]]:
    return Clock(0.0, led.value("timestep.tick_ns", steps, "barrier", "ticks"), False), []


def _no_clock(
    profile: HardwareProfile, led: Ledger, tiles: int, chips: int, steps: int
) -> tuple[Clock, list[FieldUse]]:
    raise ProfileError(
        f"{profile.name}: timestep.mode is async (fully event-driven, no global step), so the "
        "barrier-step latency model does not apply; use a barrier or fixed_tick profile"
    )


CLOCKS: Final = MappingProxyType(
    {"barrier": _barrier_clock, "fixed_tick": _tick_clock, "async": _no_clock}
)
