"""Literature energy accountings at 45 nm: the paper's formula, our exact counts, the ANN twin.

All use `HOROWITZ_45NM`: E_MAC = 4.6 pJ (fp32 multiply 3.7 + add 0.9), E_AC = 0.9 pJ (fp32 add).
They need no hardware profile; `sad_deploy.energy` re-exports them next to the profile model.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Final, Literal

from sad_deploy.counts import OpCounts, plain
from sad_deploy.errors import ConfigError, ProfileError
from sad_deploy.hwprofile import HardwareProfile

PJ_PER_MJ: Final = 1e9


@dataclass(frozen=True, slots=True)
class Costs45nm:
    """The 45 nm fp32 constants of the SNN energy literature, with their source."""

    mac_pj: float
    ac_pj: float
    source: str


HOROWITZ_45NM: Final = Costs45nm(
    mac_pj=4.6,
    ac_pj=0.9,
    source="Horowitz, ISSCC 2014 (45 nm, 0.9 V): fp32 multiply 3.7 pJ + add 0.9 pJ = E_MAC, "
    "fp32 add 0.9 pJ = E_AC; as used by Yao et al., Spike-driven Transformer (NeurIPS 2023) "
    "and the SAD paper (NeurIPS 2024)",
)


@dataclass(frozen=True, slots=True)
class LiteratureEnergy:
    """A literature-style energy figure: total, terms and the operation counts behind them."""

    method: str
    total_mj: float
    terms_mj: Mapping[str, float]
    ops: Mapping[str, float]
    constants: Costs45nm

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form for the report layer."""
        return dict(plain(self))


@dataclass(frozen=True, slots=True)
class LayerRecord:
    """One synapse layer for the paper formula.

    `dense_ops`: dense FLOPs (MACs) of one time step; `input_firing_rate`: mean spikes per
    input element per step; `steps`: time steps it runs (a real-input first layer computed once
    and repeated has steps=1); `is_first_layer`: charged at E_MAC on its dense FLOPs.
    """

    dense_ops: int
    input_firing_rate: float
    steps: int
    is_first_layer: bool = False


def costs_45nm(profile: HardwareProfile | None = None) -> Costs45nm:
    """The 45 nm constants: `HOROWITZ_45NM`, or read from `profile` and checked to agree."""
    if profile is None:
        return HOROWITZ_45NM
    mac, ac = profile.require("energy.mac_pj"), profile.require("energy.ac_pj")
    ref = HOROWITZ_45NM
    if not (math.isclose(mac, ref.mac_pj) and math.isclose(ac, ref.ac_pj)):
        raise ProfileError(
            f"{profile.name}: energy.mac_pj={mac:g} and energy.ac_pj={ac:g} differ from the "
            f"literature's E_MAC={ref.mac_pj:g} / E_AC={ref.ac_pj:g} pJ; literature accountings "
            "need the fp32 45 nm values (use abstract-45nm or no profile)"
        )
    src = profile.source_of("energy.mac_pj") or profile.name
    return Costs45nm(mac_pj=mac, ac_pj=ac, source=f"profile {profile.name}: {src}")


def _literature(
    method: str, c: Costs45nm, terms: dict[str, tuple[float, float]]
) -> LiteratureEnergy:
    """Build a result from term -> (operations, pJ per operation)."""
    mj = {t: ops * pj / PJ_PER_MJ for t, (ops, pj) in terms.items()}
    return LiteratureEnergy(
        method=method,
        total_mj=math.fsum(mj.values()),
        terms_mj=MappingProxyType(mj),
        ops=MappingProxyType({t: ops for t, (ops, _) in terms.items()}),
        constants=c,
    )


def paper_sops(layers: Iterable[LayerRecord]) -> tuple[float, float]:
    """(first-layer FLOPs, SOPs) with SOPs = sum of fr x T x FLOPs over the other layers."""
    first = sops = 0.0
    for i, layer in enumerate(layers):
        if not 0.0 <= layer.input_firing_rate <= 1.0 or layer.steps < 0 or layer.dense_ops < 0:
            raise ConfigError(
                f"layer record {i}: expected dense_ops >= 0, steps >= 0 and a firing rate in "
                f"[0, 1], got {layer}"
            )
        if layer.is_first_layer:
            first += layer.dense_ops * layer.steps
        else:
            sops += layer.input_firing_rate * layer.steps * layer.dense_ops
    return first, sops


def paper_formula(
    first_layer_flops: float, sops: float, *, profile: HardwareProfile | None = None
) -> LiteratureEnergy:
    """The SAD paper's recipe: E = E_MAC x first-layer FLOPs + E_AC x SOPs."""
    c = costs_45nm(profile)
    terms = {"first_layer_mac": (first_layer_flops, c.mac_pj), "sop": (sops, c.ac_pj)}
    return _literature("paper_formula", c, terms)


def paper_formula_from_layers(
    layers: Iterable[LayerRecord], *, profile: HardwareProfile | None = None
) -> LiteratureEnergy:
    """`paper_formula` on per-layer records (see `paper_sops`)."""
    return paper_formula(*paper_sops(layers), profile=profile)


def exact_45nm(
    counts: OpCounts,
    *,
    macs: Literal["dense", "effective"] = "dense",
    profile: HardwareProfile | None = None,
) -> LiteratureEnergy:
    """Our per-tensor counts at 45 nm: E_MAC x MACs (dense or effective) + E_AC x ACs
    + E_MAC x host FLOPs."""
    c = costs_45nm(profile)
    mac_count = counts.mac_dense if macs == "dense" else counts.mac_effective
    terms = {
        "mac": (float(mac_count), c.mac_pj),
        "ac": (float(counts.ac), c.ac_pj),
        "host": (float(counts.host_flops), c.mac_pj),
    }
    return _literature(f"exact_45nm_{macs}", c, terms)


def ann_counterpart(
    total_dense_ops: float, *, profile: HardwareProfile | None = None
) -> LiteratureEnergy:
    """The same network as an ANN: every synapse op a MAC, E = E_MAC x all FLOPs."""
    c = costs_45nm(profile)
    return _literature("ann_counterpart", c, {"mac": (total_dense_ops, c.mac_pj)})
