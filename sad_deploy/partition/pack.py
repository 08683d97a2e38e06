"""Slices onto cores for the optimized strategy: locality order, then sharing cores.

1. Slices are ordered by locality: image, Morton code of the tile centre in normalised
   (H, W) coordinates (conv stacks keep layers spatially aligned), layer, channel tile,
   input-channel part (the parts of a split tile sit next to each other).
2. Complementary pairs (``pair_plan``): a slice that is heavy in one resource and light in
   the others (a producer whose consumers' fine tiles use up its fan-out edges while its
   memory stays empty) rides on the core of a slice of another group whose summed per-slice
   bounds still fit every limit (a memory-bound layer with fan-out to spare). One guest per
   host slice; the guest's slices are spread evenly over the host's, both in locality order,
   so a guest lands near its own image and spatial position.
3. Consecutive small slices (every bound <= half its limit) share a core while their summed
   bounds fit.

Sums of per-slice upper bounds bound the core's use (fan-in and fan-out unions are at most
the sums), so every shared core fits; the independent checker re-derives it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from sad_deploy.partition.place import SliceInfo


def _morton(h: np.ndarray, w: np.ndarray, bits: int = 10) -> np.ndarray:
    code = np.zeros_like(h, dtype=np.int64)
    for b in range(bits):
        code |= ((h >> b) & 1) << (2 * b + 1)
        code |= ((w >> b) & 1) << (2 * b)
    return code


def _tile_keys(info: SliceInfo) -> np.ndarray:
    """(image, morton, layer, channel tile, part, slice) sort keys of every slice of a group."""
    n, c, h, w = np.meshgrid(*(np.arange(g) for g in info.grid), indexing="ij")
    scale = 1 << 10
    hc = ((h * info.tile[2] + np.minimum((h + 1) * info.tile[2], info.view[2])) * scale) // (
        2 * info.view[2]
    )
    wc = ((w * info.tile[3] + np.minimum((w + 1) * info.tile[3], info.view[3])) * scale) // (
        2 * info.view[3]
    )
    code = _morton(np.minimum(hc, scale - 1), np.minimum(wc, scale - 1))
    flat = np.arange(math.prod(info.grid)).reshape(info.grid)
    cols = [n, code, np.full_like(n, info.order), c, flat]
    base = np.stack([x.ravel() for x in cols], axis=1)
    k = info.parts
    rows = np.repeat(base, k, axis=0)
    part = np.tile(np.arange(k), len(base))
    return np.column_stack([rows[:, :4], part, rows[:, 4] * k + part])


@dataclass(frozen=True, slots=True)
class SlotClass:
    """The soma slices (``partial`` False) or the other parts of one group, and their bound."""

    group: int
    partial: bool
    count: int
    need: np.ndarray
    batch: int
    order: int


def slot_classes(infos: list[SliceInfo], names: list[str]) -> list[SlotClass]:
    """Two classes per group (index 2 * group + partial); an unsplit group's second is empty."""
    out = []
    for gi, info in enumerate(infos):
        tiles = math.prod(info.grid)
        for partial, bounds in ((False, info.bounds), (True, info.part_bounds)):
            count = tiles * (info.parts - 1) if partial else tiles
            need = np.array([bounds[r] for r in names], dtype=np.float64)
            out.append(SlotClass(gi, partial, count, need, info.view[0], info.order))
    return out


@dataclass(frozen=True, slots=True)
class Pairing:
    """``count`` slices of slot class ``guest`` ride on slices of class ``host`` (indices)."""

    guest: int
    host: int
    count: int


def pair_plan(classes: list[SlotClass], cap: np.ndarray, small: np.ndarray) -> list[Pairing]:
    """Which slot class rides on which class's cores (greedy, lightest guests first).

    Only groups that are not small (those pack consecutively) take part; a class is either
    a guest or a host. A guest prefers hosts with the same batch size and the nearest
    topological position (spatially aligned, so nearby on the mesh after locality ordering).
    """
    finite = np.isfinite(cap)
    load = [
        float(np.where(finite, c.need / np.where(finite, cap, 1.0), 0.0).sum()) for c in classes
    ]
    cand = [k for k, c in enumerate(classes) if c.count > 0 and not small[c.group]]
    free = {k: classes[k].count for k in cand}
    role: dict[int, str] = {}
    plan: list[Pairing] = []
    for g in sorted(cand, key=lambda k: (load[k], k)):
        if role.get(g) == "host":
            continue
        cg = classes[g]
        hosts = [
            h
            for h in cand
            if h != g
            and role.get(h) != "guest"
            and free[h] > 0
            and classes[h].batch == cg.batch
            and bool((cg.need + classes[h].need <= cap).all())
        ]
        hosts.sort(key=lambda h: (abs(classes[h].order - cg.order), h))
        left = cg.count
        for h in hosts:
            n = min(left, free[h])
            plan.append(Pairing(g, h, n))
            free[h] -= n
            left -= n
            role[g], role[h] = "guest", "host"
            if left == 0:
                break
    return plan


def _spread(n: int, k: int) -> np.ndarray:
    """``k`` indices spread evenly over range(n) (k <= n)."""
    return (np.arange(k, dtype=np.int64) * n) // max(k, 1)


def _host_positions(
    plan: list[Pairing], cls: np.ndarray, n_classes: int
) -> tuple[np.ndarray, np.ndarray]:
    """(guest positions, their hosts' positions) in locality order, per ``plan``."""
    by_class = np.argsort(cls, kind="stable")
    bounds = np.concatenate([[0], np.cumsum(np.bincount(cls, minlength=n_classes))])
    left = {g: by_class[bounds[g] : bounds[g + 1]] for g in {p.guest for p in plan}}
    free = {h: by_class[bounds[h] : bounds[h + 1]] for h in {p.host for p in plan}}
    guests, hosts = [], []
    for p in plan:
        rem, slots = left[p.guest], free[p.host]
        pick_g = _spread(len(rem), p.count) if p.count < len(rem) else np.arange(len(rem))
        pick_h = _spread(len(slots), p.count) if p.count < len(slots) else np.arange(len(slots))
        guests.append(rem[pick_g])
        hosts.append(slots[pick_h])
        left[p.guest] = np.delete(rem, pick_g)
        free[p.host] = np.delete(slots, pick_h)
    if not guests:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(guests), np.concatenate(hosts)


def packed_cores(infos: list[SliceInfo], limits: Mapping[str, float]) -> dict[str, np.ndarray]:
    """Slices in locality order; complementary pairs and consecutive small slices share."""
    if not infos:
        return {}
    keys, owner = [], []
    for gi, info in enumerate(infos):
        k = _tile_keys(info)
        keys.append(k)
        owner.append(np.full(len(k), gi))
    allk = np.concatenate(keys)
    own = np.concatenate(owner)
    order = np.lexsort(allk[:, ::-1].T)
    names = list(limits)
    classes = slot_classes(infos, names)
    need = np.array(
        [np.maximum(classes[2 * g].need, classes[2 * g + 1].need) for g in range(len(infos))]
    )
    cap = np.array([limits[r] for r in names])
    small = np.asarray((need <= cap / 2).all(axis=1), dtype=bool)
    g_of = own[order]
    cls = 2 * g_of + (allk[order, 4] > 0)
    plan = pair_plan(classes, cap, small)
    guests, hosts = _host_positions(plan, cls, len(classes))
    new = np.ones(len(order), dtype=bool)
    new[guests] = False
    used = np.zeros(len(names))
    prev = -2
    for pos in np.nonzero(small[g_of])[0].tolist():
        g = int(g_of[pos])
        if pos == prev + 1 and (used + need[g] <= cap).all():
            new[pos] = False
            used = used + need[g]
        else:
            used = need[g].copy()
        prev = pos
    core_of = np.cumsum(new) - 1
    core_of[guests] = core_of[hosts]
    result: dict[str, np.ndarray] = {}
    inverse = np.empty(len(order), dtype=np.int64)
    inverse[order] = core_of
    start = 0
    for gi, info in enumerate(infos):
        count = len(keys[gi])
        flat = allk[start : start + count, -1]
        arr = np.empty(count, dtype=np.int64)
        arr[flat] = inverse[start : start + count]
        result[info.name] = arr
        start += count
    return result
