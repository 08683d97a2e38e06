"""The compiled placement: where every neuron-group slice lives, and the traffic it implies.

Cores are numbered system-wide, chip-major: ``core = chip * cores_per_chip + local``; a core's
mesh position is that of its tile on its chip (``HardwareProfile.core_xy``) and its chip's
coordinates in the chip mesh (``chip_shape``, first dimension fastest). The slice of group
``g`` at grid position (n, c, h, w) holds neurons
``[n*tN:(n+1)*tN, c*tC:(c+1)*tC, h*tH:(h+1)*tH, w*tW:(w+1)*tW]`` of the group's (N, C, H, W)
view and sits on core ``cores[((n*gC + c)*gH + h)*gW + w]``.

A group split by input channels (``parts`` > 1) has, per tile, its soma on ``cores`` (where its
neurons live and spike from) and parts 1.. on ``part_cores[tile, part - 1]``; part k holds, of
every synapse op named in ``splits``, the input channels whose offset inside the op's channel
group lies in [bounds[k], bounds[k + 1]), and sends its partial sums to the soma as graded
spikes. Part 0 (the soma) also holds the group's direct (synapse-free) inputs.

Saved as JSON with sorted keys (deterministic bytes for equal placements), the integer arrays
as runs of arithmetic progressions (``intruns``: the official-size file is a third as large).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from sad_deploy.errors import ArtifactError
from sad_deploy.partition.intruns import pack_ints, unpack_ints

SCHEMA = "sad_deploy.placement/2"


@dataclass(frozen=True, slots=True, eq=False)
class SliceTable:
    """The slices of one neuron group: tile sizes, grid and the core of every tile (int64)."""

    group: str
    view: tuple[int, int, int, int]
    tile: tuple[int, int, int, int]
    grid: tuple[int, int, int, int]
    cores: np.ndarray
    parts: int = 1
    part_cores: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), dtype=np.int64))
    splits: tuple[tuple[str, tuple[int, ...]], ...] = ()

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SliceTable):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    __hash__ = None  # type: ignore[assignment]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {
            "group": self.group,
            "view": list(self.view),
            "tile": list(self.tile),
            "grid": list(self.grid),
            "cores": pack_ints(self.cores),
            "parts": self.parts,
            "part_cores": pack_ints(self.part_cores) if self.parts > 1 else None,
            "splits": [[op, list(b)] for op, b in self.splits],
        }

    def part_core(self, flat: int, part: int) -> int:
        """The core of input-channel part ``part`` of tile ``flat`` (part 0: the soma)."""
        if part == 0:
            return int(self.cores[flat])
        return int(self.part_cores[flat, part - 1])

    def tile_sizes(self) -> np.ndarray:
        """Neurons in every tile, in flat (row-major) order: the volumes of ``tile_box``."""
        per_axis = [np.minimum(np.arange(1, g + 1) * t, s) - np.arange(g) * t
                    for g, t, s in zip(self.grid, self.tile, self.view, strict=True)]  # fmt: skip
        return np.einsum("a,b,c,d->abcd", *per_axis).reshape(-1)

    def tile_box(self, flat: int) -> tuple[tuple[int, int], ...]:
        """The [lo, hi) box of tile ``flat`` on each axis."""
        idx = []
        rest = flat
        for g in reversed(self.grid):
            rest, r = divmod(rest, g)
            idx.append(r)
        idx.reverse()
        return tuple(
            (i * t, min((i + 1) * t, s)) for i, t, s in zip(idx, self.tile, self.view, strict=True)
        )


@dataclass(frozen=True, slots=True, eq=False)
class CorePositions:
    """Where the used cores sit, as columns: core, chip, on-chip core, global mesh x/y/z.

    Global x/y place the chip meshes side by side (x + chip_x * width_tiles, ...); z is the
    third chip-mesh coordinate of 3-D systems.
    """

    core: np.ndarray
    chip: np.ndarray
    local: np.ndarray
    xyz: np.ndarray

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CorePositions):
            return NotImplemented
        return all(
            np.array_equal(getattr(self, f.name), getattr(other, f.name)) for f in fields(self)
        )

    __hash__ = None  # type: ignore[assignment]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {f.name: pack_ints(getattr(self, f.name)) for f in fields(self)}

    def of(self, core: int) -> tuple[int, int, tuple[int, int, int]]:
        """(chip, local core, global xyz) of a used core."""
        i = int(np.searchsorted(self.core, core))
        if i >= len(self.core) or self.core[i] != core:
            raise KeyError(f"core {core} is not used by this placement")
        x, y, z = (int(v) for v in self.xyz[i])
        return int(self.chip[i]), int(self.local[i]), (x, y, z)


@dataclass(frozen=True, slots=True)
class Traffic:
    """Expected traffic per time step (each layer's step counted once), rate-weighted.

    ``packets``: spike packets between distinct cores (one per destination slice, an upper
    bound where slices share a core); ``spike_hops``: packets x mesh hops (global Manhattan
    distance over tiles, chip meshes placed side by side); ``chip_crossings``: packets whose
    source and destination chips differ; ``exact`` is False when hop sums were estimated
    from a uniform sample of destination tiles. ``partial_sum_packets``: the graded packets
    of input-channel split groups (partial sums to the soma core, one per neuron, part and
    step), already included in ``packets`` and ``spike_hops``.
    """

    packets: float
    intra_core_pairs: float
    spike_hops: float
    chip_crossings: float
    core_to_host_spikes: float
    host_to_core_values: float
    exact: bool = True
    partial_sum_packets: float = 0.0


@dataclass(frozen=True, slots=True, eq=False)
class Placement:
    """Every slice's core, the host ops, the traffic and the core counts of one mapping."""

    profile: str
    strategy: str
    slices: tuple[SliceTable, ...]
    positions: CorePositions
    node_group: dict[str, str]
    host_nodes: tuple[str, ...]
    host_groups: tuple[str, ...]
    traffic: Traffic
    cores_used: int
    chips_used: int
    core_lower_bound: int
    cores_per_chip: int
    chip_shape: tuple[int, ...]
    default_rate: float
    notes: tuple[str, ...] = field(default=())

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Placement):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    __hash__ = None  # type: ignore[assignment]

    def table(self, group: str) -> SliceTable:
        """The slice table of ``group``."""
        for t in self.slices:
            if t.group == group:
                return t
        raise KeyError(f"group {group!r} is not on cores (host groups: {self.host_groups})")

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "slices":
                out[f.name] = [t.to_dict() for t in value]
            elif f.name == "positions":
                out[f.name] = value.to_dict()
            elif f.name == "traffic":
                out[f.name] = asdict(value)
            else:
                out[f.name] = list(value) if isinstance(value, tuple) else value
        out["schema"] = SCHEMA
        return out

    def save(self, path: str | Path) -> None:
        """Write the placement as deterministic JSON."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        Path(path).write_text(text + "\n")

    @classmethod
    def load(cls, path: str | Path) -> Placement:
        """Read a placement written by ``save``."""
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ArtifactError(
                f"cannot read placement {path}: {exc}; re-run the partitioner"
            ) from exc
        return cls.from_dict(data, str(path))

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "placement") -> Placement:
        """Rebuild a placement from ``to_dict`` output."""
        if data.get("schema") != SCHEMA:
            raise ArtifactError(
                f"{where}: schema {data.get('schema')!r} is not {SCHEMA!r}; re-run the partitioner"
            )
        t4 = _tuple4
        slices = tuple(
            SliceTable(
                s["group"],
                t4(s["view"]),
                t4(s["tile"]),
                t4(s["grid"]),
                unpack_ints(s["cores"], f"{where}: cores of {s['group']}"),
                int(s.get("parts", 1)),
                _part_cores(s, where),
                tuple((op, tuple(int(x) for x in b)) for op, b in s.get("splits", [])),
            )
            for s in data["slices"]
        )
        p = data["positions"]
        positions = CorePositions(
            *(
                unpack_ints(p[k], f"{where}: positions.{k}")
                for k in ("core", "chip", "local", "xyz")
            )
        )
        return cls(
            profile=data["profile"],
            strategy=data["strategy"],
            slices=slices,
            positions=positions,
            node_group=dict(data["node_group"]),
            host_nodes=tuple(data["host_nodes"]),
            host_groups=tuple(data["host_groups"]),
            traffic=Traffic(**data["traffic"]),
            cores_used=data["cores_used"],
            chips_used=data["chips_used"],
            core_lower_bound=data["core_lower_bound"],
            cores_per_chip=data["cores_per_chip"],
            chip_shape=tuple(data["chip_shape"]),
            default_rate=data["default_rate"],
            notes=tuple(data["notes"]),
        )


def _tuple4(v: list[int]) -> tuple[int, int, int, int]:
    return (int(v[0]), int(v[1]), int(v[2]), int(v[3]))


def _part_cores(s: dict[str, Any], where: str) -> np.ndarray:
    if int(s.get("parts", 1)) <= 1:
        return np.zeros((0, 0), dtype=np.int64)
    return unpack_ints(s["part_cores"], f"{where}: part cores of {s['group']}")
