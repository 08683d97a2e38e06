"""Count storage: bytes per (node, core, step) cell, compact columns vs full int64 rows.

A placed run produces count blocks like these: neuron nodes give updates, spikes and the
routing fields of every (core, step), synapse nodes only synaptic events. This script makes
such blocks for a synthetic placement (``--cores`` cores, ``--steps`` steps, ``--nodes``
node pairs) and stores them twice in the same process:

* ``baseline``: what the accumulator kept before: node, core and step as int64 plus an int64
  row of all 16 OpCounts fields per cell (152 bytes);
* ``compact``: ``CountAccumulator`` (only the given fields, narrowed; int32 cores and steps).

It then freezes the compact accumulator into a ``CountTable`` and checks its totals and
per-core sums against the baseline's. Peak memory of the freeze is traced with tracemalloc
(numpy reports its buffers there). Run: ``.venv/bin/python bench/counts.py [--cores N]``;
ends with one ``RESULT`` line.
"""

from __future__ import annotations

import argparse
import time
import tracemalloc

import numpy as np

from sad_deploy.counts import FIELD_NAMES, CountAccumulator

NEURON_FIELDS = (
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


Blocks = list[tuple[str, dict[str, np.ndarray]]]


def _blocks(cores: int, steps: int, nodes: int, seed: int) -> Blocks:
    """(node, fields) blocks over every (core, step) of a node's share of the cores."""
    rng = np.random.default_rng(seed)
    out = []
    share = max(1, cores // nodes)
    for i in range(nodes):
        n = share * steps
        spikes = rng.integers(0, 300, n)
        neuron = {f: rng.integers(0, 1024, n) for f in NEURON_FIELDS}
        neuron["spikes"] = spikes
        neuron["hops_ew"] = spikes * rng.integers(0, 40, n)
        out.append((f"lif{i}", neuron))
        out.append((f"conv{i}", {"ac": spikes * rng.integers(0, 2000, n)}))
    return out


def _keys(cores: int, steps: int, nodes: int, i: int) -> tuple[np.ndarray, np.ndarray]:
    share = max(1, cores // nodes)
    core = np.tile(np.arange(share) + (i // 2) * share, steps)
    return core, np.repeat(np.arange(steps), share)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cores", type=int, default=200_000)
    ap.add_argument("--steps", type=int, default=12)
    ap.add_argument("--nodes", type=int, default=20)
    args = ap.parse_args()
    blocks = _blocks(args.cores, args.steps, args.nodes, seed=0)
    baseline_bytes, acc = 0, CountAccumulator()
    total = np.zeros(len(FIELD_NAMES), dtype=np.int64)
    core_ac = np.zeros(args.cores, dtype=np.int64)
    for i, (node, fields) in enumerate(blocks):
        core, step = _keys(args.cores, args.steps, args.nodes, i)
        rows = np.zeros((len(core), len(FIELD_NAMES)), dtype=np.int64)
        for name, v in fields.items():
            rows[:, FIELD_NAMES.index(name)] = v
        total += rows.sum(axis=0)
        np.add.at(core_ac, core, rows[:, FIELD_NAMES.index("ac")])
        baseline_bytes += rows.nbytes + 3 * 8 * len(core)  # + int64 node, core, step
        acc.add_block(node, core, step, **fields)
    cells = sum(len(f[next(iter(f))]) for _, f in blocks)
    compact_bytes = sum(b[1].nbytes + b[2].nbytes + sum(c.nbytes for c in b[3].fields.values())
                        for b in acc._blocks)  # fmt: skip
    tracemalloc.start()
    t0 = time.perf_counter()
    table = acc.freeze()
    freeze_s = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    exact = [getattr(table.total, f) for f in FIELD_NAMES] == total.tolist()
    steps = table.core_steps()
    got_ac = np.zeros(args.cores, dtype=np.int64)
    np.add.at(got_ac, steps.cores[steps.core_index], steps.column("ac"))
    exact = exact and bool(np.array_equal(got_ac, core_ac))
    print(f"{cells:,} cells; baseline {baseline_bytes / cells:.1f} B/cell, compact "
          f"{compact_bytes / cells:.1f} B/cell; freeze {freeze_s:.2f} s, peak "
          f"{peak / 2**20:.0f} MiB; totals exact: {exact}")  # fmt: skip
    print(f"RESULT cells={cells} baseline_bytes_per_cell={baseline_bytes / cells:.1f} "
          f"compact_bytes_per_cell={compact_bytes / cells:.1f} "
          f"mem_ratio={compact_bytes / baseline_bytes:.4f} freeze_s={freeze_s:.2f} "
          f"freeze_peak_bytes_per_cell={peak / cells:.1f} exact={exact}")  # fmt: skip


if __name__ == "__main__":
    main()
