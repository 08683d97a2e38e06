"""Latency cells: peak memory and time of the per-cell times, narrow columns vs int64 copies.

A placed official SAD run has 38,218,174 (core, step) cells. The latency model computes each
cell's compute and network time from its count columns. This script builds that many cells
with the fields a placed run sets (random counts, in the narrow types the count table keeps)
and computes the times twice in the same process:

* ``baseline``: every one of the 16 fields copied to int64 first, then the sums (what
  `latency_cells` did before it took one narrow column at a time);
* ``current``: `latency_cells._cell_times`.

It checks that both give bitwise the same times. Peak memory is traced with tracemalloc (numpy
reports its buffers there). Run: ``.venv/bin/python bench/latency_cells.py [--cells N]``;
ends with one ``RESULT`` line.
"""

from __future__ import annotations

import argparse
import time
import tracemalloc
from collections.abc import Callable, Mapping

import numpy as np

from sad_deploy.counts.columns import Columns
from sad_deploy.counts.core_steps import CoreSteps
from sad_deploy.counts.ops import FIELD_NAMES
from sad_deploy.energy import MAC_RULES
from sad_deploy.latency_cells import _COMPUTE, _NETWORK, _NEURON_TIME, _cell_times

OFFICIAL_CELLS = 38_218_174
SET_FIELDS = (  # the fields a placed run's (core, step) cells carry
    "ac",
    "mac_dense",
    "mac_effective",
    "neuron_updates_active",
    "neuron_updates_inactive",
    "spikes",
    "packets",
    "packets_in",
    "intra_tile_packets",
    "hops_ew",
    "hops_ns",
    "chip_crossings",
)
UNIT_NS = {e: 1.0 + 0.25 * i for i, (e, _) in enumerate((*_COMPUTE, *_NETWORK))} | {
    "neuron_update_active": 2.5,
    "neuron_update_inactive": 0.5,
}

Times = tuple[np.ndarray, np.ndarray]


def baseline_times(cells: CoreSteps, t: Mapping[str, float], site: str, neuron: str) -> Times:
    """The previous formula: all 16 fields as int64 arrays at once, sums in the same order."""
    col = {f: cells.column(f) for f in FIELD_NAMES}
    a, i = col["neuron_updates_active"], col["neuron_updates_inactive"]
    compute = _NEURON_TIME[neuron](a, i, t["neuron_update_active"], t["neuron_update_inactive"])
    weighted = np.zeros(cells.cols.n, dtype=np.float64)
    for e, f in _COMPUTE:
        weighted = weighted + col[f] * t[e]
    compute = compute + weighted
    rule = MAC_RULES[site]  # type: ignore[index]
    if rule.core_field is not None:
        compute = compute + col[rule.core_field] * t[rule.event]
    network = np.zeros(cells.cols.n, dtype=np.float64)
    for e, f in _NETWORK:
        network = network + col[f] * t[e]
    return compute, network


def make_cells(n: int, seed: int) -> CoreSteps:
    """``n`` cells over 84 steps with random counts in each set field."""
    rng = np.random.default_rng(seed)
    fields = {f: rng.integers(0, 3000, n, dtype=np.int64) for f in SET_FIELDS}
    cols = Columns.of(n, fields)  # narrowed, as the count table stores them
    del fields
    steps = 84
    core = rng.integers(0, max(1, n // steps), n, dtype=np.int64)
    cores, index = np.unique(core, return_inverse=True)
    return CoreSteps(cores, index.reshape(-1), rng.integers(0, steps, n), cols, steps)


def traced(fn: Callable[[], Times]) -> tuple[Times, float, float]:
    """``fn()``, its peak traced memory (bytes) and its time (s)."""
    tracemalloc.start()
    start = time.perf_counter()
    out = fn()
    seconds = time.perf_counter() - start
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return out, float(peak), seconds


def main() -> None:
    """Build the cells, run both formulas, check them, print the RESULT line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", type=int, default=OFFICIAL_CELLS)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    cells = make_cells(args.cells, args.seed)
    site, neuron = "core", "serial"
    base, base_peak, base_s = traced(lambda: baseline_times(cells, UNIT_NS, site, neuron))
    cur, cur_peak, cur_s = traced(lambda: _cell_times(cells, UNIT_NS, site, neuron))
    bitwise = all(np.array_equal(x, y) for x, y in zip(base, cur, strict=True))
    gib = 2.0**30
    print(f"baseline: peak {base_peak / gib:.2f} GiB in {base_s:.1f} s")
    print(f"current:  peak {cur_peak / gib:.2f} GiB in {cur_s:.1f} s, bitwise equal: {bitwise}")
    print(
        f"RESULT cells={args.cells} baseline_peak_gib={base_peak / gib:.2f} "
        f"current_peak_gib={cur_peak / gib:.2f} mem_ratio={cur_peak / base_peak:.3f} "
        f"time_ratio={cur_s / base_s:.3f} bitwise={bitwise}"
    )


if __name__ == "__main__":
    main()
