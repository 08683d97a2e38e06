"""Slices onto cores, cores onto chips, chips and cores onto mesh positions.

* ``sequential``: layer by layer (topological order), tile by tile in row-major order, one
  slice per core, consecutive core numbers (filling chip 0 first), tiles of the mesh in
  index order. This is the PACMAN/Lava-style baseline.
* ``optimized``:
  1. slices go onto cores in locality order, sharing cores where their summed per-slice
     bounds fit (complementary pairs and small layers; ``pack``);
  2. cores go to chips: either cut in locality order, or by a (lambda-1) hypergraph partition
     of coarse core blocks (Mt-KaHyPar if installed, else METIS on the weighted graph), the
     cut with fewer rate-weighted chip crossings wins;
  3. on each chip, cores follow a serpentine path over the tiles; chips of a grown system
     follow a serpentine path over the chip mesh; small systems get a swap refinement that
     minimises rate-weighted spike x hops.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from sad_deploy.hwprofile import HardwareProfile

Serp = list[tuple[int, ...]]


@dataclass(frozen=True, slots=True)
class SliceInfo:
    """Locality key inputs of one group's tiles and its per-slice bounds.

    ``bounds`` holds for the soma slice of every tile (the only slice when unsplit),
    ``part_bounds`` for its other input-channel parts.
    """

    name: str
    order: int
    grid: tuple[int, int, int, int]
    tile: tuple[int, int, int, int]
    view: tuple[int, int, int, int]
    bounds: Mapping[str, float]
    part_bounds: Mapping[str, float]
    parts: int = 1


def sequential_cores(infos: list[SliceInfo]) -> dict[str, np.ndarray]:
    """One core per slice, layer after layer, tiles in row-major order."""
    out: dict[str, np.ndarray] = {}
    nxt = 0
    for info in sorted(infos, key=lambda i: i.order):
        count = math.prod(info.grid) * info.parts
        out[info.name] = np.arange(nxt, nxt + count, dtype=np.int64)
        nxt += count
    return out


def serpentine(shape: tuple[int, ...]) -> Serp:
    """Coordinates of a boustrophedon walk over a grid (first axis fastest)."""
    if len(shape) == 1:
        return [(i,) for i in range(shape[0])]
    inner = serpentine(shape[:-1])
    out: Serp = []
    for k in range(shape[-1]):
        seq = inner if k % 2 == 0 else inner[::-1]
        out.extend((*c, k) for c in seq)
    return out


def chip_mesh_shape(profile: HardwareProfile, chips: int) -> tuple[int, ...]:
    """The chip mesh used: the profile's shape when it holds ``chips``, else a near-cube."""
    shape = profile.system.chip_mesh.shape
    if shape is not None and math.prod(shape) >= chips:
        return tuple(shape)
    dims = profile.system.chip_mesh.dims
    side = max(1, math.ceil(chips ** (1.0 / dims) - 1e-9))
    out = [side] * dims
    for d in reversed(range(dims)):
        while out[d] > 1 and math.prod([*out[:d], out[d] - 1, *out[d + 1 :]]) >= chips:
            out[d] -= 1
    return tuple(out)


def tile_slots(profile: HardwareProfile) -> list[int]:
    """On-chip core indices in serpentine tile order (the order cores of a chip are filled)."""
    per_chip = profile.cores_per_chip or 1
    mesh = profile.chip.mesh
    if mesh.topology != "mesh2d" or mesh.width_tiles is None or mesh.height_tiles is None:
        return list(range(per_chip))
    cpt = profile.chip.cores_per_tile
    slots: list[int] = []
    for x, y in serpentine((mesh.width_tiles, mesh.height_tiles)):
        tile = y * mesh.width_tiles + x
        slots.extend(c for c in range(tile * cpt, (tile + 1) * cpt) if c < per_chip)
    return slots[:per_chip] if len(slots) >= per_chip else list(range(per_chip))


def core_geometry(
    profile: HardwareProfile, n_cores: int, chip_shape: tuple[int, ...], snake: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(chip, local core, global xyz, chip coordinates) of system cores 0..n_cores-1."""
    per_chip = profile.cores_per_chip or 1
    chip = np.arange(n_cores) // per_chip
    k = np.arange(n_cores) % per_chip
    local = np.asarray(tile_slots(profile) if snake else list(range(per_chip)))[k]
    xy = np.array([profile.core_xy(int(c)) for c in range(per_chip)], dtype=np.int64)
    mesh = profile.chip.mesh
    width = mesh.width_tiles or per_chip
    height = mesh.height_tiles or 1
    order = serpentine(chip_shape) if snake else _row_major(chip_shape)
    coords = np.array(order, dtype=np.int64)[chip]
    gxyz = np.zeros((n_cores, 3), dtype=np.int64)
    gxyz[:, 0] = xy[local, 0] + coords[:, 0] * width
    if coords.shape[1] > 1:
        gxyz[:, 1] = xy[local, 1] + coords[:, 1] * height
    else:
        gxyz[:, 1] = xy[local, 1]
    if coords.shape[1] > 2:
        gxyz[:, 2] = coords[:, 2]
    if mesh.topology != "mesh2d":
        gxyz[:, :2] = 0
        if coords.shape[1] >= 1:
            gxyz[:, 0] = coords[:, 0]
    return chip, local, gxyz, coords


def _row_major(shape: tuple[int, ...]) -> Serp:
    out: Serp = []
    for flat in range(math.prod(shape)):
        c, rest = [], flat
        for n in shape:
            rest, r = divmod(rest, n)
            c.append(r)
        out.append(tuple(c))
    return out
