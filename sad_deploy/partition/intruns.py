"""Integer arrays in JSON as runs of arithmetic progressions.

Many of a placement's arrays hold runs: the chip of each used core repeats for a chip's worth
of cores, on-chip indices and mesh coordinates climb in steps, a small group's cores count up.
(Large groups' cores interleave with other groups' and form short runs.) As plain JSON lists
they made the official `placement.json` 170 MB; as runs it is 54 MB. ``pack_ints`` writes an
array (row-major for 1-D, column by column for 2-D, where the runs are) as

    {"shape": [...], "runs": [first_0, step_0, count_0, first_1, ...]}

run k holding ``first_k + step_k * i`` for i < count_k, or as ``{"shape", "values"}`` when
runs would not be shorter. ``unpack_ints`` inverts either exactly.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sad_deploy.errors import ArtifactError


def _runs(flat: np.ndarray) -> np.ndarray | None:
    """(k, 3) [first, step, count] of greedy maximal runs, or None when they save nothing.

    A run takes the difference after its first element and extends while it holds; the
    difference into the next run's first element is then free (a jump between two runs).
    """
    n = len(flat)
    d = np.diff(flat)
    ends = np.append(1 + np.flatnonzero(d[1:] != d[:-1]), len(d))  # equal-difference segments
    if 3 * len(ends) >= n:
        return None
    runs, p = [], 0
    while p < n:
        if p == n - 1:
            runs.append((int(flat[p]), 0, 1))
            break
        end = int(ends[np.searchsorted(ends, p, side="right")])  # first segment end past p
        runs.append((int(flat[p]), int(d[p]), end - p + 1))
        p = end + 1
    return np.asarray(runs, dtype=np.int64)


def pack_ints(a: np.ndarray) -> dict[str, Any]:
    """JSON-ready runs (or values) of integer array ``a`` (1-D or 2-D)."""
    flat = np.asarray(a, dtype=np.int64).ravel(order="F")
    runs = _runs(flat)
    if runs is not None and runs.size < len(flat):
        return {"shape": list(a.shape), "runs": runs.reshape(-1).tolist()}
    return {"shape": list(a.shape), "values": flat.tolist()}


def unpack_ints(data: dict[str, Any], where: str) -> np.ndarray:
    """The int64 array ``pack_ints`` wrote; ``where`` names it in errors."""
    shape = tuple(int(s) for s in data.get("shape", ()))
    if "values" in data:
        flat = np.asarray(data["values"], dtype=np.int64)
    elif "runs" in data:
        runs = np.asarray(data["runs"], dtype=np.int64).reshape(-1, 3)
        first, step, count = runs.T
        offsets = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
        flat = np.repeat(first, count) + np.repeat(step, count) * offsets
    else:
        raise ArtifactError(f"{where}: neither 'runs' nor 'values'; re-run the partitioner")
    if flat.size != int(np.prod(shape)):
        raise ArtifactError(
            f"{where}: {flat.size} values for shape {list(shape)}; the file is damaged, "
            "re-run the partitioner"
        )
    return np.ascontiguousarray(flat.reshape(shape, order="F"))
