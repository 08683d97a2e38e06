"""Partitioner benchmark: the official SAD graph (traced) and the SAD-shaped BEV trunk.

For each (graph, profile): cores and chips against the core lower bound, inter-core packets
and spike x hops of the optimized mapping against sequential fill, and mapping time. Goals:
<= 1.1x the core lower bound, >= 50 % fewer packets, >= 60 % fewer spike x hops, < 60 s.
Where a mapping cannot exist, the PartitionError is printed (it names layer, resource, need
and capacity). Rates: 0.1 spikes/neuron/step everywhere (no calibration run here). Groups
whose fan-in exceeds a core's are split by input channels on chips with graded spikes; their
partial sums (one graded packet per neuron, part and step) are part of the packets and
spike x hops of both strategies. ``--waste N`` lists the N layers whose cores (a shared
core counted as a share per slice) most exceed their own lower bound (neurons or synapse
memory over the per-core limit).

Usage: .venv/bin/python bench/partition.py [--skip-official] [--skip-synthetic]
       [--profiles loihi2,loihi1] [--waste N]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, replace

import numpy as np

from sad_deploy.errors import PartitionError
from sad_deploy.hwprofile import load_profile
from sad_deploy.ir import Graph
from sad_deploy.partition import Placement, find_groups, partition
from sad_deploy.partition.resources import bits_per_synapse
from sad_deploy.partition.split import core_limits, group_floor
from sad_deploy.partition.synthetic import sad_shaped_graph


@dataclass
class Run:
    placement: Placement | None
    seconds: float
    error: str = ""


def _run(graph: Graph, profile: str, strategy: str, mux: bool) -> Run:
    t0 = time.perf_counter()
    try:
        pl = partition(graph, load_profile(profile), strategy=strategy, multiplex_batch=mux)
        return Run(pl, time.perf_counter() - t0)
    except PartitionError as err:
        return Run(None, time.perf_counter() - t0, str(err))


def _pair(graph: Graph, profile: str, mux: bool) -> tuple[Run, Run]:
    """Optimized and sequential runs; a baseline that outgrows the system (while the
    optimized mapping fits) is mapped on as many chips as it needs, and says so."""
    opt, seq = _run(graph, profile, "optimized", mux), _run(graph, profile, "sequential", mux)
    if opt.placement is not None and seq.placement is None and "chips" in seq.error:
        t0 = time.perf_counter()
        pl = partition(
            graph, load_profile(profile), strategy="sequential", multiplex_batch=mux, chips=10**9
        )
        seq = Run(pl, time.perf_counter() - t0, "over the system's chips: " + seq.error)
    return opt, seq


def _official() -> Graph:
    from sad_deploy.sad import build_model
    from sad_deploy.trace import example_inputs, trace

    model = build_model("models/official/config.yaml")
    return trace(model, example_inputs(model.cfg))


def _describe(tag: str, opt: Run, seq: Run, results: dict[str, str]) -> None:
    print(f"\n== {tag}")
    for name, run in (("optimized", opt), ("sequential", seq)):
        if run.placement is None:
            print(f"  {name:10s} {run.seconds:6.1f} s  PartitionError: {run.error}")
            continue
        p, t = run.placement, run.placement.traffic
        if run.error:
            print(f"  {name:10s} (does not fit the system; mapped on more chips) {run.error}")
        print(
            f"  {name:10s} {run.seconds:6.1f} s  cores {p.cores_used:,} (lower bound "
            f"{p.core_lower_bound:,}, x{p.cores_used / max(p.core_lower_bound, 1):.3f})  "
            f"chips {p.chips_used:,}  host groups {len(p.host_groups)}  packets/step "
            f"{t.packets:.4g}  spike*hops/step {t.spike_hops:.4g}  chip crossings/step "
            f"{t.chip_crossings:.4g}  host->core values/step {t.host_to_core_values:.4g}  "
            f"partial-sum packets/step {t.partial_sum_packets:.4g}"
            + ("" if t.exact else "  (hops sampled)")
        )
        for note in p.notes:
            if "split" in note or "tiled as optimized" in note:
                print(f"    note: {note}")
    key = tag.split()[0]
    if opt.placement is not None:
        p = opt.placement
        results[f"{key}_cores"] = str(p.cores_used)
        results[f"{key}_lb_ratio"] = f"{p.cores_used / max(p.core_lower_bound, 1):.3f}"
        results[f"{key}_chips"] = str(p.chips_used)
        results[f"{key}_map_s"] = f"{opt.seconds:.1f}"
    else:
        results[f"{key}_status"] = "no_fit"
    if opt.placement is not None and seq.placement is not None:
        a, b = opt.placement.traffic, seq.placement.traffic
        dp = 1 - a.packets / b.packets if b.packets else 0.0
        dh = 1 - a.spike_hops / b.spike_hops if b.spike_hops else 0.0
        print(
            f"  optimized vs sequential: {100 * dp:.1f} % fewer packets, {100 * dh:.1f} % "
            f"fewer spike*hops, {seq.placement.cores_used / opt.placement.cores_used:.2f}x "
            "fewer cores"
        )
        results[f"{key}_packets_cut"] = f"{dp:.3f}"
        results[f"{key}_hops_cut"] = f"{dh:.3f}"


def _waste(graph: Graph, profile: str, placement: Placement, top: int) -> None:
    """Per layer: cores held (shared cores split evenly) minus the layer's own floor."""
    prof = load_profile(profile)
    groups = find_groups(graph).by_name()  # a table's view is multiplexed where so run
    limits, bits = core_limits(prof), bits_per_synapse(prof)
    share = np.zeros(placement.positions.core.max(initial=0) + 1)
    held = {t.group: np.concatenate([t.cores, t.part_cores.ravel()]) for t in placement.slices}
    for cores in held.values():
        np.add.at(share, cores, 1.0)
    rows = []
    for t in placement.slices:
        group = replace(groups[t.group], view=t.view)
        floor = group_floor(graph, group, limits, bits, prof.core.conv_weight_sharing)
        used = float((1.0 / share[held[t.group]]).sum())
        rows.append((used - floor, used, floor, t))
    print(f"    layers furthest above their own floor (total {sum(r[0] for r in rows):,.0f}):")
    for extra, used, floor, t in sorted(rows, key=lambda r: -r[0])[:top]:
        print(
            f"      {extra:9,.0f} over  {used:10,.0f} cores vs floor {floor:10,.0f}  {t.group}"
            f"  tile {t.tile} parts {t.parts}"
        )


def main() -> None:
    """Run the benchmark and print a RESULT line."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--skip-official", action="store_true")
    ap.add_argument("--skip-synthetic", action="store_true")
    ap.add_argument("--profiles", default="loihi2,loihi1", help="comma-separated profiles")
    ap.add_argument("--waste", type=int, default=0, help="list the N most wasteful layers")
    args = ap.parse_args()
    profiles = args.profiles.split(",")
    results: dict[str, str] = {}
    if not args.skip_official:
        t0 = time.perf_counter()
        graph = _official()
        print(f"official SAD traced in {time.perf_counter() - t0:.1f} s: {len(graph.nodes)} nodes")
        for prof in profiles:
            opt, seq = _pair(graph, prof, False)
            _describe(f"official_{prof} (batch of 18 images side by side)", opt, seq, results)
            if opt.placement is None and "chips" in opt.error:
                opt, seq = _pair(graph, prof, True)
                _describe(
                    f"official_{prof}_mux (encoder images time-multiplexed)", opt, seq, results
                )
            if args.waste and opt.placement is not None:
                _waste(graph, prof, opt.placement, args.waste)
    if not args.skip_synthetic:
        graph = sad_shaped_graph(stages=("bev",))
        print("\nSAD-shaped synthetic BEV trunk + decoder (70x200x200, 9 steps; not traced)")
        for prof in ("loihi2", "loihi1"):
            opt, seq = _pair(graph, prof, False)
            _describe(f"bev_{prof} (synthetic)", opt, seq, results)
    print("RESULT " + " ".join(f"{k}={v}" for k, v in results.items()))


if __name__ == "__main__":
    main()
