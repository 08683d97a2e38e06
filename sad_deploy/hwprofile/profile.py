"""The top-level `HardwareProfile` model, its accessors and derived geometry helpers.

A profile file has these top-level keys (sections documented in `hardware` and `costs`):

    schema_version: 1
    name: loihi1              # shipped profiles are named after their file stem
    description: ...
    inherits: <name>          # optional: deep-merge onto another profile, child wins
    sources: {KEY: "paraphrased reference", ...}
    chip, system, core, numerics, energy, latency, timestep

Unknown values are `null`; `HardwareProfile.require(path)` turns a null that a run needs into a
`ProfileError` naming the profile, the field path and the fix.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, Field, PrivateAttr, StrictStr, ValidationError, model_validator
from pydantic_core import PydanticCustomError

from sad_deploy.errors import ProfileError
from sad_deploy.hwprofile.costs import Energy, Latency, Timestep
from sad_deploy.hwprofile.hardware import Chip, Core, Numerics, System
from sad_deploy.hwprofile.values import FROZEN, Quantity, int_of

PROBLEMS_ERROR = "profile_problems"
"""Error type of the cross-field check; its ctx holds `problems: [(path, expected, got)]`."""


@dataclass(frozen=True, slots=True)
class CoreCapacity:
    """Plain limits of one core; None = no limit (unconstrained chip) or unknown."""

    neurons: int | None
    synapse_mem_bits: int | None
    bits_per_synapse: int | None
    synapses: int | None
    fanin_axons: int | None
    fanout_edges: int | None
    dest_cores: int | None


class HardwareProfile(BaseModel):
    """A validated, immutable hardware profile."""

    model_config = FROZEN

    schema_version: Literal[1] = Field(description="Profile schema version (currently 1).")
    name: StrictStr = Field(
        pattern=r"^[a-z0-9][a-z0-9_.-]*$", description="Profile name (file stem when shipped)."
    )
    description: StrictStr | None = Field(default=None, description="One line on what is modelled.")
    inherits: StrictStr | None = Field(
        default=None,
        description="Name of the profile this one was merged onto (informational here).",
    )
    sources: dict[StrictStr, StrictStr] = Field(
        min_length=1, description="Source key -> paraphrased reference; every `src` must be one."
    )
    chip: Chip = Field(description="One chip.")
    system: System = Field(default_factory=lambda: System(), description="The chip system.")
    core: Core = Field(default_factory=lambda: Core(), description="Per-core limits.")
    numerics: Numerics = Field(description="Number formats.")
    energy: Energy = Field(default_factory=lambda: Energy(), description="Energy per event.")
    latency: Latency = Field(default_factory=lambda: Latency(), description="Latency per event.")
    timestep: Timestep = Field(description="How a time step ends.")

    _origin: Path | None = PrivateAttr(None)

    @model_validator(mode="after")
    def _cross_checks(self) -> HardwareProfile:
        problems = [*self._source_problems(), *self._shape_problems()]
        if problems:
            raise PydanticCustomError(
                PROBLEMS_ERROR,
                "{summary}",
                {"summary": "; ".join(f"{p}: {e}" for p, e, _ in problems), "problems": problems},
            )
        return self

    def _source_problems(self) -> Iterator[tuple[str, str, object]]:
        known = ", ".join(sorted(self.sources))
        for path, q in self.quantities().items():
            if q.src is not None and q.src not in self.sources:
                yield f"{path}.src", f"a key of the sources table ({known})", q.src
        for path, obj in (
            ("chip.mesh", self.chip.mesh),
            ("system.chip_mesh", self.system.chip_mesh),
        ):
            if obj.src is not None and obj.src not in self.sources:
                yield f"{path}.src", f"a key of the sources table ({known})", obj.src

    def _shape_problems(self) -> Iterator[tuple[str, str, object]]:
        topo = self.chip.mesh.topology
        if topo != "none" and self.chip.cores is None:
            yield "chip.cores", f"a core count for topology {topo}", None
        per_core = self.core.per_core
        cores = self.chip.cores
        if per_core is not None and cores is not None and len(per_core) != cores.v:
            yield "core.per_core", f"one entry per core ({int(cores.v)})", len(per_core)
        avail = int_of(self.system.cores_available_per_chip)
        if avail is not None and self.chip.cores is not None and avail > self.chip.cores.v:
            yield "system.cores_available_per_chip", "at most chip.cores", avail
        if self.timestep.mode == "fixed_tick" and self.timestep.tick_ns is None:
            yield "timestep.tick_ns", "a tick length for mode fixed_tick", None

    # ---- generic access -------------------------------------------------------------------

    @property
    def origin(self) -> Path | None:
        """The YAML file this profile was loaded from, if any."""
        return self._origin

    def scaled_to(self, chips: int, mesh_shape: tuple[int, ...]) -> HardwareProfile:
        """The same architecture as a system of ``chips`` chips wired as ``mesh_shape``.

        For single-chip profiles whose placement grew to several chips (up to max_chips); the
        result is validated like any profile, so exceeding max_chips raises ProfileError.
        """
        if chips == self.chips:
            return self
        data = self.model_dump(mode="json", exclude_none=False)
        # Structural constants chosen by the mapping, so they carry no source.
        data["system"]["chips"] = chips
        data["system"]["chip_mesh"].update(shape=list(mesh_shape), kind=None, src=None)
        try:
            scaled = type(self).model_validate(data)
        except ValidationError as err:
            raise ProfileError(f"{self.name}: cannot scale to {chips} chips: {err}") from None
        scaled._origin = self._origin
        return scaled

    def lookup(self, path: str) -> object:
        """The raw value at a dotted field path such as `energy.synop_pj`."""
        obj: object = self
        for part in path.split("."):
            if not isinstance(obj, BaseModel) or part not in type(obj).model_fields:
                raise KeyError(f"{self.name}: no profile field {path!r} (failed at {part!r})")
            obj = getattr(obj, part)
        return obj

    def quantity(self, path: str) -> Quantity | None:
        """The quantity at `path`, or None when the profile leaves it unknown."""
        obj = self.lookup(path)
        if obj is not None and not isinstance(obj, Quantity):
            raise KeyError(f"{self.name}: field {path!r} is not a numeric leaf")
        return obj

    def value(self, path: str) -> float | None:
        """The plain value at `path`, or None when unknown."""
        q = self.quantity(path)
        return None if q is None else float(q.v)

    def require(self, path: str) -> float:
        """The value at `path`; raises ProfileError naming profile, path and fix when null."""
        q = self.quantity(path)
        if q is None:
            raise self.unknown(path)
        return float(q.v)

    def require_int(self, path: str) -> int:
        """Like `require`, for whole-number fields."""
        return int(self.require(path))

    def unknown(self, path: str) -> ProfileError:
        """The error for a run that needs `path` while the profile leaves it null."""
        where = f" ({self._origin})" if self._origin is not None else ""
        return ProfileError(
            f"{self.name}: {path} is unknown (null); set it in the profile{where} "
            "or pick a profile that defines it"
        )

    def quantities(self) -> dict[str, Quantity]:
        """Every non-null numeric leaf, keyed by dotted path."""
        return dict(_walk(self, ""))

    def source_of(self, path: str) -> str | None:
        """`kind, KEY: reference` for the quantity at `path` (None if unknown or bare)."""
        q = self.quantity(path)
        if q is None or q.src is None:
            return None
        return f"{q.kind}, {q.src}: {self.sources[q.src]}"

    # ---- derived helpers ------------------------------------------------------------------

    @property
    def is_unconstrained(self) -> bool:
        """True for the abstract chip: no core, memory or mesh limits, only operation counts."""
        return self.chip.mesh.topology == "none"

    @property
    def accepts_graded_input(self) -> bool:
        """Whether real-valued inputs can go onto cores: float numerics or graded spikes > 0."""
        num = self.numerics
        return num.format == "float32" or num.graded_spike_bits.v > 0

    @property
    def chips(self) -> int:
        """Chips in the system."""
        return int(self.system.chips.v)

    @property
    def cores_per_chip(self) -> int | None:
        """Cores a deployment may use on one chip (None when unconstrained)."""
        avail = int_of(self.system.cores_available_per_chip)
        return avail if avail is not None else int_of(self.chip.cores)

    @property
    def total_cores(self) -> int | None:
        """Usable cores in the whole system (None when unconstrained)."""
        per_chip = self.cores_per_chip
        return None if per_chip is None else per_chip * self.chips

    @property
    def n_tiles(self) -> int | None:
        """Tiles holding the chip's cores (None when unconstrained)."""
        cores = int_of(self.chip.cores)
        return None if cores is None else -(-cores // self.chip.cores_per_tile)

    def capacity(self, core: int = 0) -> CoreCapacity:
        """Limits of on-chip core `core` (per-core overrides applied)."""
        if self.is_unconstrained:
            return CoreCapacity(None, None, None, None, None, None, None)
        lim = self.core
        neurons, mem = lim.max_neurons, lim.synapse_mem_bits
        if lim.per_core is not None:
            entry = lim.per_core[self._check_core(core)]
            neurons = entry.max_neurons or neurons
            mem = entry.synapse_mem_bits or mem
        mem_bits, bps = int_of(mem), int_of(lim.bits_per_synapse)
        synapses = None if mem_bits is None or bps is None else mem_bits // bps
        return CoreCapacity(
            neurons=int_of(neurons),
            synapse_mem_bits=mem_bits,
            bits_per_synapse=bps,
            synapses=synapses,
            fanin_axons=int_of(lim.max_fanin_axons),
            fanout_edges=int_of(lim.max_fanout_edges),
            dest_cores=int_of(lim.max_dest_cores),
        )

    def _check_core(self, core: int) -> int:
        cores = int_of(self.chip.cores)
        if cores is None or not 0 <= core < cores:
            raise ProfileError(f"{self.name}: core index {core} is outside 0..{cores}")
        return core

    def core_tile(self, core: int) -> int:
        """Tile index of on-chip core `core`: tile = core // cores_per_tile."""
        return self._check_core(core) // self.chip.cores_per_tile

    def core_xy(self, core: int) -> tuple[int, int]:
        """Mesh coordinates (x, y) of core `core`'s tile; tiles are numbered x-first."""
        mesh = self.chip.mesh
        tile = self.core_tile(core)
        if mesh.topology != "mesh2d" or mesh.width_tiles is None:
            return (tile, 0)
        return (tile % mesh.width_tiles, tile // mesh.width_tiles)

    def tiles_xy(self, cores: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`core_xy` of many on-chip cores at once (the abstract chip: (core, 0))."""
        cores = np.asarray(cores, dtype=np.int64)
        if self.is_unconstrained:
            return cores, np.zeros_like(cores)
        tile = cores // self.chip.cores_per_tile
        mesh = self.chip.mesh
        if mesh.topology != "mesh2d" or mesh.width_tiles is None:
            return tile, np.zeros_like(tile)
        return tile % mesh.width_tiles, tile // mesh.width_tiles

    def tile_hops(self, a: int, b: int) -> tuple[int, int]:
        """(east-west, north-south) hops between cores a and b with dimension-order routing.

        hops = (|x_a - x_b|, |y_a - y_b|); zero on a crossbar (no hop geometry).
        """
        if self.chip.mesh.topology != "mesh2d":
            self._check_core(a)
            self._check_core(b)
            return (0, 0)
        (xa, ya), (xb, yb) = self.core_xy(a), self.core_xy(b)
        return (abs(xa - xb), abs(ya - yb))

    def split_core(self, global_core: int) -> tuple[int, int]:
        """(chip, on-chip core) of a system-wide core index (chip-major numbering)."""
        per_chip = self.cores_per_chip
        total = self.total_cores
        if per_chip is None or total is None or not 0 <= global_core < total:
            raise ProfileError(f"{self.name}: global core {global_core} is outside 0..{total}")
        return divmod(global_core, per_chip)

    def chip_coords(self, chip: int) -> tuple[int, ...]:
        """Coordinates of `chip` in the chip mesh (first dimension fastest)."""
        if not 0 <= chip < self.chips:
            raise ProfileError(f"{self.name}: chip {chip} is outside 0..{self.chips}")
        shape = self.system.chip_mesh.shape
        if shape is None:
            if self.chips == 1:
                return (0,) * self.system.chip_mesh.dims
            raise self.unknown("system.chip_mesh.shape")
        coords = []
        for n in shape:
            chip, c = divmod(chip, n)
            coords.append(c)
        return tuple(coords)

    def chip_hops(self, a: int, b: int) -> int:
        """Chip-to-chip link crossings between chips a and b: sum of |coordinate differences|."""
        return sum(
            abs(p - q) for p, q in zip(self.chip_coords(a), self.chip_coords(b), strict=True)
        )

    def barrier_ns(self, tiles: int) -> float:
        """On-chip barrier time for a step spanning `tiles` tiles."""
        model = self.latency.barrier
        if model is None:
            raise self.unknown("latency.barrier")
        return model.at(tiles)

    def multichip_barrier_ns(self, chips: int) -> float:
        """Extra barrier time for a step spanning `chips` chips (0 for one chip)."""
        if chips <= 1:
            return 0.0
        model = self.latency.barrier_multichip
        if model is None:
            raise self.unknown("latency.barrier_multichip")
        return model.at(chips)


def _walk(obj: object, prefix: str) -> Iterator[tuple[str, Quantity]]:
    """Yield (dotted path, quantity) for every quantity below `obj`."""
    if isinstance(obj, Quantity):
        yield prefix, obj
    elif isinstance(obj, BaseModel):
        for name in type(obj).model_fields:
            yield from _walk(getattr(obj, name), f"{prefix}.{name}" if prefix else name)
    elif isinstance(obj, list):
        for i, item in enumerate(obj):
            yield from _walk(item, f"{prefix}.{i}")
