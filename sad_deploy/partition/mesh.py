"""An assignment's cores on the system: the chips it takes, and the mesh slot of every core.

``chip_count`` refuses an assignment that needs more chips than allowed; ``map_to_mesh`` lays
the cores out (``place.core_geometry``) and, for the optimized strategy, first permutes them
across chips to cut rate-weighted chip crossings (``refine.refine_chips``), then swaps their
slots to cut spike x hops (``refine.refine_swaps``). The rest of ``partition`` (tilings, slice
tables, traffic) lives in ``mapper``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from sad_deploy.hwprofile import HardwareProfile
from sad_deploy.partition import errors as perr
from sad_deploy.partition.hypergraph import PairTerm
from sad_deploy.partition.place import chip_mesh_shape, core_geometry
from sad_deploy.partition.placement import CorePositions
from sad_deploy.partition.refine import refine_chips, refine_swaps


@dataclass(frozen=True, slots=True)
class MeshMapping:
    """Every group's slice cores after refinement, and the geometry of the system's slots."""

    cores: dict[str, np.ndarray]
    per_chip: int
    chip: np.ndarray  # per slot: its chip, its core within the chip, its global mesh x/y/z
    local: np.ndarray
    xyz: np.ndarray
    shape: tuple[int, ...]  # the chip mesh
    notes: tuple[str, ...]  # how the cores were spread over the chips, where they were

    def positions(self) -> CorePositions:
        """The slots that hold at least one slice, in slot order."""
        taken = np.zeros(len(self.chip), dtype=bool)
        for arr in self.cores.values():  # a mask, not np.unique: millions of cores, no sort
            if len(arr):
                taken[arr] = True
        used = np.flatnonzero(taken).astype(np.int64)
        return CorePositions(used, self.chip[used], self.local[used], self.xyz[used])


def allowed_chips(profile: HardwareProfile, chips: int | None) -> float:
    """Chips the system may use: ``chips``, else the profile's ``chips`` or ``system.max_chips``."""
    if chips is not None:
        return float(chips)
    if profile.chips > 1:
        return float(profile.chips)
    max_chips = profile.system.max_chips
    return float(max_chips.v) if max_chips is not None else math.inf


def chips_needed(
    profile: HardwareProfile, n_cores: int, chips: int | None, multiplexed: bool = False,
    bound: bool = False,
) -> tuple[int, int]:  # fmt: skip
    """(cores per chip, chips) that ``n_cores`` cores take; refuses more chips than allowed.

    ``chips`` overrides the profile's system size (``chips`` or ``system.max_chips``);
    ``bound`` says that ``n_cores`` is a lower bound (the error then says "at least").
    """
    per_chip = n_cores if profile.is_unconstrained else (profile.cores_per_chip or 1)
    per_chip = max(per_chip, 1)
    n_chips = max(1, math.ceil(n_cores / per_chip))
    allowed = allowed_chips(profile, chips)
    if n_chips > allowed:
        raise perr.too_many_chips(
            n_cores, n_chips, int(allowed), per_chip, profile.name, bound, multiplexed
        )
    return per_chip, n_chips


def chip_count(
    profile: HardwareProfile, cores: Mapping[str, np.ndarray], chips: int | None,
    multiplexed: bool = False,
) -> tuple[int, int, int]:  # fmt: skip
    """(cores, cores per chip, chips) of an assignment (``chips_needed``)."""
    n_cores = 1 + max((int(c.max()) for c in cores.values() if len(c)), default=-1)
    return (n_cores, *chips_needed(profile, n_cores, chips, multiplexed))


def _geometry(
    profile: HardwareProfile, n_slots: int, n_chips: int, snake: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, tuple[int, ...]]:
    if profile.is_unconstrained:
        zeros = np.zeros(n_slots, dtype=np.int64)
        return zeros, np.arange(n_slots), np.zeros((n_slots, 3), np.int64), zeros[:, None], (1,)
    shape = chip_mesh_shape(profile, n_chips)
    chip, local, xyz, coords = core_geometry(profile, n_slots, shape, snake)
    return chip, local, xyz, coords, shape


def map_to_mesh(
    profile: HardwareProfile,
    strategy: str,
    terms: list[PairTerm],
    cores: Mapping[str, np.ndarray],
    counts: tuple[int, int, int],
) -> MeshMapping:
    """Cores -> chips -> mesh slots, given ``chip_count``'s (cores, cores per chip, chips)."""
    n_cores, per_chip, n_chips = counts
    optimized = strategy == "optimized"
    notes: tuple[str, ...] = ()
    if optimized and not profile.is_unconstrained:
        perm, how = refine_chips(terms, cores, n_cores, per_chip)
        cores = {k: perm[v] for k, v in cores.items()}
        notes = (f"chips: {how}",)
    n_slots = n_chips * per_chip
    chip, local, xyz, _, shape = _geometry(profile, n_slots, n_chips, optimized)
    if optimized:
        pos = refine_swaps(terms, cores, xyz, n_slots)
        cores = {k: pos[v] for k, v in cores.items()}
    return MeshMapping(dict(cores), per_chip, chip, local, xyz, shape, notes)
