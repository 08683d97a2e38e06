"""Refinements of a core order: chip assignment by hypergraph partitioning, swaps on the mesh.

Both return a permutation ``perm`` of core numbers (old core -> new core); a core's chip is
``new // cores_per_chip`` and its place on the chip follows ``new % cores_per_chip``.

Chip assignment coarsens cores into blocks of consecutive (locality-ordered) cores; each
source block is one hyperedge over the blocks its spikes reach, weighted by its rate-weighted
pairs, and Mt-KaHyPar minimises the (lambda-1) connectivity with one chip per part and each
part at most a chip's cores. Without ``mtkahypar`` the blocks go to METIS (``pymetis``) as a
graph with symmetric rate-weighted edges (a clique-free star expansion: source -> destination).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from sad_deploy.partition.hypergraph import PairTerm, core_edges

MAX_BLOCKS = 4096
SWAP_MAX_CORES = 256
SWAP_ROUNDS = 200

_MTK: object | None = None


def _mtkahypar() -> object | None:
    """The Mt-KaHyPar module initialised once (None when it is not installed)."""
    global _MTK
    if _MTK is None:
        try:
            import mtkahypar
        except ImportError:
            return None
        _MTK = mtkahypar.initialize(1)
    return _MTK


def block_edges(
    terms: list[PairTerm], cores: Mapping[str, np.ndarray], block: int, n_blocks: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Aggregated (src block, dst block, weight) over all terms, self-loops dropped."""
    acc: np.ndarray = np.zeros(0)
    keys: np.ndarray = np.zeros(0, dtype=np.int64)
    for s, d, w, _ in core_edges(terms, cores):
        k = (s // block) * n_blocks + d // block
        keys = np.concatenate([keys, k])
        acc = np.concatenate([acc, w])
        if len(keys) > 4_000_000:
            keys, inv = np.unique(keys, return_inverse=True)
            acc = np.bincount(inv, weights=acc)
    keys, inv = np.unique(keys, return_inverse=True)
    acc = np.bincount(inv, weights=acc) if len(keys) else acc
    src, dst = keys // n_blocks, keys % n_blocks
    keep = src != dst
    return src[keep], dst[keep], acc[keep]


def _crossings(src: np.ndarray, dst: np.ndarray, w: np.ndarray, part: np.ndarray) -> float:
    return float(w[part[src] != part[dst]].sum())


def _partition_blocks(
    n_blocks: int,
    sizes: np.ndarray,
    edges: tuple[np.ndarray, np.ndarray, np.ndarray],
    k: int,
    cap: int,
) -> np.ndarray | None:
    src, dst, w = edges
    iw = np.maximum(1, np.round(w / max(w.max(initial=1.0), 1e-12) * 10_000)).astype(np.int64)
    mtk = _mtkahypar()
    if mtk is not None:
        import mtkahypar

        ctx = mtk.context_from_preset(mtkahypar.PresetType.DETERMINISTIC)  # type: ignore[attr-defined]
        ctx.set_partitioning_parameters(k, 0.03, mtkahypar.Objective.KM1)
        ctx.set_individual_target_block_weights([cap] * k)
        ctx.logging = False
        mtkahypar.set_seed(1)
        order = np.argsort(src, kind="stable")
        s_sorted, d_sorted, w_sorted = src[order], dst[order], iw[order]
        heads, starts = np.unique(s_sorted, return_index=True)
        bounds = [*starts.tolist(), len(s_sorted)]
        nets = [
            [int(h), *d_sorted[bounds[i] : bounds[i + 1]].tolist()] for i, h in enumerate(heads)
        ]
        weights = [int(w_sorted[bounds[i] : bounds[i + 1]].sum()) for i in range(len(heads))]
        hg = mtk.create_hypergraph(  # type: ignore[attr-defined]
            ctx, n_blocks, len(nets), nets, sizes.astype(int).tolist(), weights
        )
        part = hg.partition(ctx)
        return np.array([part.block_id(i) for i in range(n_blocks)], dtype=np.int64)
    import pymetis

    adj: list[dict[int, int]] = [{} for _ in range(n_blocks)]
    for a, b, c in zip(src.tolist(), dst.tolist(), iw.tolist(), strict=True):
        adj[a][b] = adj[a].get(b, 0) + c
        adj[b][a] = adj[b].get(a, 0) + c
    xadj, adjncy, eweights = [0], [], []
    for row in adj:
        for b in sorted(row):
            adjncy.append(b)
            eweights.append(row[b])
        xadj.append(len(adjncy))
    opts = pymetis.Options(seed=1)
    _, parts = pymetis.part_graph(
        k,
        xadj=xadj,
        adjncy=adjncy,
        eweights=eweights,
        vweights=sizes.astype(int).tolist(),
        options=opts,
    )
    return np.asarray(parts, dtype=np.int64)


def refine_chips(
    terms: list[PairTerm], cores: Mapping[str, np.ndarray], n_cores: int, per_chip: int
) -> tuple[np.ndarray, str]:
    """A core permutation that lowers rate-weighted chip crossings, and what was used."""
    identity = np.arange(n_cores, dtype=np.int64)
    k = math.ceil(n_cores / per_chip)
    if k <= 1:
        return identity, "one chip"
    block = max(1, math.ceil(n_cores / MAX_BLOCKS), per_chip // 8)
    while per_chip % block:
        block -= 1
    if block >= per_chip:  # a block per chip: any block -> chip map cuts the same edges
        return identity, "locality cut (too many chips to coarsen below one block per chip)"
    n_blocks = math.ceil(n_cores / block)
    sizes = np.array([min(block, n_cores - b * block) for b in range(n_blocks)])
    edges = block_edges(terms, cores, block, n_blocks)
    if len(edges[0]) == 0:
        return identity, "no inter-block traffic"
    base = (np.arange(n_blocks) * block) // per_chip
    part = _partition_blocks(n_blocks, sizes, edges, k, per_chip)
    if part is None or any(sizes[part == p].sum() > per_chip for p in range(k)):
        return identity, "locality cut (partitioner exceeded chip capacity)"
    if _crossings(*edges, part) >= _crossings(*edges, base):
        return identity, "locality cut (fewer crossings than the partitioner's)"
    new = np.empty(n_cores, dtype=np.int64)
    fill = np.zeros(k, dtype=np.int64)
    for b in range(n_blocks):
        p = part[b]
        for c in range(b * block, min((b + 1) * block, n_cores)):
            new[c] = p * per_chip + fill[p]
            fill[p] += 1
    tool = "mtkahypar" if _mtkahypar() is not None else "pymetis"
    return new, f"{tool} (lambda-1) chip partition of {n_blocks} core blocks"


def refine_swaps(
    terms: list[PairTerm], cores: Mapping[str, np.ndarray], slot_xyz: np.ndarray, n_cores: int
) -> np.ndarray:
    """Greedy best-pair swaps of cores over positions, minimising sum w * |dx|+|dy|+|dz|."""
    identity = np.arange(n_cores, dtype=np.int64)
    if n_cores > SWAP_MAX_CORES or n_cores < 3:
        return identity
    m = len(slot_xyz)
    weight = np.zeros((m, m))
    for s, d, w, _ in core_edges(terms, cores):
        np.add.at(weight, (s, d), w)
    sym = weight + weight.T
    np.fill_diagonal(sym, 0.0)
    pos = identity.copy()  # core -> slot
    for _ in range(SWAP_ROUNDS):
        p = slot_xyz[pos]
        dist = np.abs(p[:, None, :] - p[None, :, :]).sum(axis=2).astype(np.float64)
        moved = sym @ dist  # moved[a, b] = cost of a's edges if a sat where b sits
        own = np.diag(moved)
        delta = moved - own[:, None] + moved.T - own[None, :] + 2 * sym * dist
        np.fill_diagonal(delta, 0.0)
        a, b = np.unravel_index(int(np.argmin(delta)), delta.shape)
        if delta[a, b] >= -1e-9:
            break
        pos[a], pos[b] = pos[b], pos[a]
    return pos
