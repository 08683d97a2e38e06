"""Energy per plan from operation counts and a hardware profile (pure functions, no executor).

Profile accounting (`estimate`), in pJ per event, reported in mJ:

    synaptic = ac * synop + MACs on cores * (mac or synop, see MAC_RULES)
    neuron   = active * neuron_update_active + inactive * neuron_update_inactive
               + spikes * spike_out
    routing  = packets * packet_out + packets_in * packet_in
               + intra_tile_packets * spike_within_tile + hops_ew * hop_east_west
               + hops_ns * hop_north_south + chip_crossings * hop_chip + barriers * barrier
    host     = (host_flops + MACs on host) * mac
    static   = P_static [mW] * units (chips or cores used) * latency [s]

Packets and hops include the partial sums that the parts of a layer split by input channel
send to its soma (``executor.parts``); ``partial_sum_packets`` names that subset and is not
charged again.

A profile value is needed only when its count is non-zero; a needed null raises `ProfileError`
(or is taken from an explicit `fallback` profile and flagged), never read as 0. With
``unknown="exclude"`` the charge is left out instead and named in `excluded`, so the total is a
stated lower bound (for example chip-to-chip hops, whose cost no vendor publishes).

Literature accountings at 45 nm (`paper_formula`, `exact_45nm`, `ann_counterpart`) live in
`sad_deploy.energy_45nm` and are re-exported here.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Final, Literal

from sad_deploy.counts import OpCounts, plain
from sad_deploy.energy_45nm import (
    HOROWITZ_45NM,
    PJ_PER_MJ,
    Costs45nm,
    LayerRecord,
    LiteratureEnergy,
    ann_counterpart,
    costs_45nm,
    exact_45nm,
    paper_formula,
    paper_formula_from_layers,
    paper_sops,
)
from sad_deploy.errors import ConfigError, ProfileError
from sad_deploy.hwprofile import HardwareProfile, Quantity

TERMS: Final = ("synaptic", "neuron", "routing", "host", "static")
FLAGGED_KINDS: Final = ("est", "derived")
"""Kinds of number a report must list as our own estimate or arithmetic."""

MacSite = Literal["chip", "core", "host"]
Unknown = Literal["raise", "exclude"]
"""What a needed null profile value does: raise `ProfileError`, or leave its charge out."""
StaticBasis = Literal["chip", "core"]


@dataclass(frozen=True, slots=True)
class FieldUse:
    """One profile value a report used: where it is, what it is worth and how it is known."""

    path: str
    value: float
    kind: str | None
    src: str | None
    note: str | None
    count: float
    term: str
    fallback: str | None = None
    """Name of the fallback profile the value came from (None: from the profile itself)."""

    @property
    def flagged(self) -> bool:
        """Whether the value is our estimate or our arithmetic (kind est or derived)."""
        return self.kind in FLAGGED_KINDS or self.fallback is not None


def cost_field(
    profile: HardwareProfile, path: str, fallback: HardwareProfile | None = None
) -> tuple[Quantity, str | None]:
    """The quantity at `path` and the fallback name it came from; ProfileError when null."""
    q = profile.quantity(path)
    if q is not None:
        return q, None
    fq = None if fallback is None else fallback.quantity(path)
    if fq is not None and fallback is not None:
        return fq, fallback.name
    raise profile.unknown(path)


class Ledger:
    """Accumulates cost per term and records every profile value used (internal helper)."""

    def __init__(
        self,
        profile: HardwareProfile,
        terms: Iterable[str],
        fallback: HardwareProfile | None = None,
        unknown: Unknown = "raise",
    ) -> None:
        self.profile, self.fallback, self.unknown = profile, fallback, unknown
        self.totals: dict[str, float] = dict.fromkeys(terms, 0.0)
        self._used: dict[tuple[str, str], FieldUse] = {}
        self._excluded: dict[str, float] = {}

    def value(self, path: str, count: float, term: str, why: str) -> float:
        """The value at `path`, recording `count` uses of it under `term`.

        An unknown value in "exclude" mode counts as 0 here, but only together with an entry
        in `excluded`, so whatever sums it is reported as a lower bound.
        """
        try:
            q, fb = cost_field(self.profile, path, self.fallback)
        except ProfileError as err:
            if self.unknown == "exclude":
                what = f"{term}: {why} ({path})"
                self._excluded[what] = self._excluded.get(what, 0.0) + count
                return 0.0
            raise ProfileError(
                f"{err}; it is needed for {count:g} {why} (or pass an explicit fallback profile)"
            ) from err
        key = (path, term)
        old = self._used.get(key)
        total = count + (old.count if old is not None else 0.0)
        self._used[key] = FieldUse(path, float(q.v), q.kind, q.src, q.note, total, term, fb)
        return float(q.v)

    def charge(self, term: str, path: str, count: float, why: str, scale: float = 1.0) -> None:
        """Add count * value * scale to `term`; a zero count needs no value."""
        if count:
            self.totals[term] += count * self.value(path, count, term, why) * scale

    @property
    def used(self) -> tuple[FieldUse, ...]:
        """The values used, in first-use order."""
        return tuple(self._used.values())

    @property
    def excluded(self) -> tuple[str, ...]:
        """One line per charge left out because its profile value is unknown."""
        name = self.profile.name
        return tuple(
            f"{what}: {count:g} events not charged, the value is null in {name}"
            for what, count in self._excluded.items()
        )


@dataclass(frozen=True, slots=True)
class MacRule:
    """Where the MACs of real-input synapse ops run, and what they cost there."""

    core_field: str | None
    """The OpCounts field of the MACs charged on cores (None: none)."""
    host_field: str | None
    """The OpCounts field of the MACs run on the host (None: none)."""
    event: str
    """Event name of the on-core cost (`energy.<event>_pj`, `latency.<event>_ns`)."""

    def on_core(self, counts: OpCounts) -> int:
        """MACs charged on cores."""
        return 0 if self.core_field is None else int(getattr(counts, self.core_field))

    def on_host(self, counts: OpCounts) -> int:
        """MACs run on the host."""
        return 0 if self.host_field is None else int(getattr(counts, self.host_field))


MAC_RULES: Final[Mapping[MacSite, MacRule]] = MappingProxyType(
    {
        # The abstract float chip computes every dense product at E_MAC.
        "chip": MacRule("mac_dense", None, "mac"),
        # A graded-spike chip sends only non-zero values; each graded event reaching a
        # synapse costs one synaptic op (the payload multiply is part of it, as on Loihi 2).
        "core": MacRule("mac_effective", None, "synop"),
        # A binary-spike chip cannot take real inputs: those ops run densely on the host.
        "host": MacRule(None, "mac_dense", "mac"),
    }
)


def mac_site(profile: HardwareProfile) -> MacSite:
    """Where a profile runs real-input synapse ops: abstract chip, graded-spike cores or host."""
    if profile.is_unconstrained:
        return "chip"
    return "core" if profile.accepts_graded_input else "host"


_EVENTS: Final[tuple[tuple[str, str, str], ...]] = (
    ("synaptic", "synop", "ac"),
    ("neuron", "neuron_update_active", "neuron_updates_active"),
    ("neuron", "neuron_update_inactive", "neuron_updates_inactive"),
    ("neuron", "spike_out", "spikes"),
    ("routing", "packet_out", "packets"),
    ("routing", "packet_in", "packets_in"),
    ("routing", "spike_within_tile", "intra_tile_packets"),
    ("routing", "hop_east_west", "hops_ew"),
    ("routing", "hop_north_south", "hops_ns"),
    ("routing", "hop_chip", "chip_crossings"),
    ("host", "mac", "host_flops"),
)
"""(term, event name, OpCounts field): one per-event energy charge of `estimate`."""


@dataclass(frozen=True, slots=True)
class EnergyReport:
    """Energy of one plan on a profile: total, breakdown by term, and the values used."""

    profile: str
    total_mj: float
    breakdown_mj: Mapping[str, float]
    fields_used: tuple[FieldUse, ...]
    excluded: tuple[str, ...]
    """Terms left out of the total, each with the reason (so the total is a lower bound)."""
    unknown: tuple[str, ...]
    """The entries of `excluded` left out because their profile value is null."""
    mac_site: MacSite
    static_basis: StaticBasis | None
    latency_s: float | None

    @property
    def flagged(self) -> tuple[FieldUse, ...]:
        """The values used that are est, derived or from a fallback profile."""
        return tuple(u for u in self.fields_used if u.flagged)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form for the report layer."""
        return dict(plain(self))


def estimate(
    counts: OpCounts,
    profile: HardwareProfile,
    *,
    latency_s: float | None = None,
    chips_used: int | None = None,
    cores_used: int | None = None,
    static_basis: StaticBasis | None = None,
    barriers: int = 0,
    site: MacSite | None = None,
    fallback: HardwareProfile | None = None,
    unknown: Unknown = "raise",
) -> EnergyReport:
    """Energy of `counts` (one plan) on `profile`; see the module docstring for the terms.

    Static power is charged only with a `latency_s`, per chip (`chips_used`, default all chips
    of the system) or per used core (`cores_used`, required then); `static_basis` None picks
    chip when the profile gives `static_chip_mw`, else core. `barriers` is the number of
    barrier synchronisations to charge at `barrier_pj` (0 leaves barrier energy out).
    """
    site = site or mac_site(profile)
    rule = MAC_RULES[site]
    led = Ledger(profile, TERMS, fallback, unknown)
    for term, event, count_field in _EVENTS:
        led.charge(term, f"energy.{event}_pj", getattr(counts, count_field), count_field)
    led.charge("synaptic", f"energy.{rule.event}_pj", rule.on_core(counts), f"MACs on {site}")
    led.charge("host", "energy.mac_pj", rule.on_host(counts), "MACs of real-input ops on host")
    led.charge("routing", "energy.barrier_pj", barriers, "barriers")
    excluded = _excluded(profile, latency_s, barriers)
    basis = None
    if latency_s is not None:
        basis = static_basis or _static_basis(profile)
        units = _static_units(profile, basis, chips_used, cores_used)
        why = f"{basis}s x {latency_s:g} s of static power"
        led.charge("static", f"energy.static_{basis}_mw", units, why, scale=latency_s * PJ_PER_MJ)
    breakdown = {t: pj / PJ_PER_MJ for t, pj in led.totals.items()}
    return EnergyReport(
        profile=profile.name,
        total_mj=math.fsum(breakdown.values()),
        breakdown_mj=MappingProxyType(breakdown),
        fields_used=led.used,
        excluded=led.excluded + excluded,
        unknown=led.excluded,
        mac_site=site,
        static_basis=basis,
        latency_s=latency_s,
    )


def _static_basis(profile: HardwareProfile) -> StaticBasis:
    """Per chip when the profile gives chip static power, else per core."""
    has_chip = profile.energy.static_chip_mw is not None
    return "core" if not has_chip and profile.energy.static_core_mw is not None else "chip"


def _static_units(
    profile: HardwareProfile, basis: StaticBasis, chips_used: int | None, cores_used: int | None
) -> int:
    if basis == "chip":
        return profile.chips if chips_used is None else chips_used
    if cores_used is None:
        raise ConfigError(
            f"{profile.name}: static power per core needs cores_used (the number of cores the "
            "placement uses); pass cores_used= or static_basis='chip'"
        )
    return cores_used


def _excluded(profile: HardwareProfile, latency_s: float | None, barriers: int) -> tuple[str, ...]:
    out = []
    if latency_s is None:
        out.append("static: no latency_s given (pass latency.estimate(...).total_s)")
    bar = profile.energy.barrier_pj
    if barriers == 0 and profile.timestep.mode == "barrier" and (bar is None or bar.v != 0):
        out.append("barrier: barriers=0 given, so barrier synchronisation energy is not charged")
    if profile.energy.include_memory:
        out.append(
            "memory: weight and state traffic are not counted (OpCounts has no memory terms)"
        )
    return tuple(out)


__all__ = [
    "FLAGGED_KINDS",
    "HOROWITZ_45NM",
    "MAC_RULES",
    "PJ_PER_MJ",
    "TERMS",
    "Costs45nm",
    "EnergyReport",
    "FieldUse",
    "LayerRecord",
    "Ledger",
    "LiteratureEnergy",
    "MacRule",
    "Unknown",
    "ann_counterpart",
    "cost_field",
    "costs_45nm",
    "estimate",
    "exact_45nm",
    "mac_site",
    "paper_formula",
    "paper_formula_from_layers",
    "paper_sops",
]
