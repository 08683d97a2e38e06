"""Executor cost: dense backend vs the torch model (official, B=1), event throughput (tiny).

Each measurement runs in its own child process (2 torch threads) so peak RSS is its own:

* ``torch``: SAD.forward + Planning on the official config (encoder on all images at once, the
  official arithmetic that the traced graph also uses), weights from the bundle's synthetic
  official state dict when available (realistic firing rates);
* ``dense``: trace (on meta tensors) and ``executor.run(..., backend="dense")`` on the same
  weights and sample, counting everything; its outputs are checked bitwise against torch's;
* ``event``: the event backend on the ``tiny`` model (BN spread so the layers fire):
  synaptic events (ACs) per second of the whole run, and of the dense backend for reference.

Goals: dense time <= 1.2x and peak memory <= 1.5x torch's; event >= 1e8 events/s on 2 cores.
``dense_cpu_ratio`` (process CPU seconds) is printed too: on a shared machine it moves less
with other load than the wall-clock ratio does.
Run: ``.venv/bin/python bench/executor.py [--config official] [--skip-official] [--quick]``
(``--quick``: the dense comparison on ``tiny``, for iterating); ends with
one ``RESULT`` line. The machine is shared: numbers are what this run measured.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import torch
from torch import nn

REPO = Path(__file__).resolve().parents[1]


def _rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


def _load_weights(model: nn.Module) -> str:
    from sad_deploy.sad import load_checkpoint

    gen = Path("/work/shared/reference/sadweights.py")
    if not gen.is_file():
        gen = REPO.parent / "shared" / "reference" / "sadweights.py"
    if not gen.is_file():
        return "random init"
    spec = importlib.util.spec_from_file_location("sadweights", gen)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    keys = str(gen.parent / "sad_official_state_dict.json")
    load_checkpoint(model, mod.make_state_dict(keys, seed=1), strict=False)
    return "sadweights seed 1"


def _setup(config: str) -> tuple[Any, dict[str, Any], str]:
    from sad_deploy.data.synthetic import SceneConfig, SyntheticDataset, collate
    from sad_deploy.sad import build_model

    torch.manual_seed(0)
    model = build_model(config)
    model.encoder_chunk = None
    weights = _load_weights(model) if config == "official" else "random init"
    sample = collate([SyntheticDataset(SceneConfig.for_model(model.cfg), 1, seed=0)[0]])
    return model, sample, weights


def _torch_plan(model: Any, sample: dict[str, Any]) -> dict[str, torch.Tensor]:
    out = model(
        sample["image"], sample["intrinsics"], sample["extrinsics"], sample["future_egomotion"]
    )
    s = model.cfg.time_receptive_field
    occupancy = (out["segmentation"].argmax(2) | out["pedestrian"].argmax(2))[:, s:].bool()
    plan = model.planning.plan(
        out["cam_front"],
        sample["sample_trajectory"][:, :, 1:],
        out["costvolume"][:, s:],
        occupancy,
        out["hdmap"],
        list(sample["command"]),
        sample["target_point"],
        sample["future_egomotion"][:, :s],
    )
    return {"segmentation": out["segmentation"], "final_traj": plan.final_traj}


def _graph_inputs(model: Any, sample: dict[str, Any]) -> dict[str, torch.Tensor]:
    from sad_deploy.tracing import planning_candidates

    trajs = planning_candidates(sample["sample_trajectory"], list(sample["command"]), model.cfg)
    keys = ("image", "intrinsics", "extrinsics", "future_egomotion", "target_point")
    return {**{k: sample[k] for k in keys}, "trajs": trajs}


def child_torch(config: str) -> dict[str, Any]:
    """Time and peak RSS of the torch model's forward + planning."""
    model, sample, weights = _setup(config)
    base = _rss_gib()
    with torch.no_grad():
        start, cpu = time.perf_counter(), time.process_time()
        out = _torch_plan(model, sample)
        seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
    torch.save(out, f"/tmp/sad_bench_executor_{config}.pt")
    return {
        "seconds": seconds, "cpu_seconds": cpu, "peak_gib": _rss_gib(), "base_gib": base,
        "weights": weights,
    }  # fmt: skip


def child_dense(config: str) -> dict[str, Any]:
    """Time and peak RSS of trace + dense executor run (all counts), checked against torch."""
    from sad_deploy.executor import run
    from sad_deploy.tracing import trace

    model, sample, _ = _setup(config)
    inputs = _graph_inputs(model, sample)
    graph = trace(model, {k: v.to("meta") for k, v in inputs.items()})
    base = _rss_gib()
    start, cpu = time.perf_counter(), time.process_time()
    result = run(graph, inputs)
    seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
    ref = torch.load(f"/tmp/sad_bench_executor_{config}.pt")
    same = all(torch.equal(result.outputs[k], v) for k, v in ref.items())
    total = result.total
    return {
        "seconds": seconds,
        "cpu_seconds": cpu,
        "peak_gib": _rss_gib(),
        "base_gib": base,
        "bitwise": same,
        "ac": total.ac,
        "mac_dense": total.mac_dense,
        "steps": result.n_steps,
    }


def child_event(config: str) -> dict[str, Any]:
    """Synaptic events per second of the event and dense backends on ``config`` (tiny)."""
    from sad_deploy.executor import BACKENDS, run
    from sad_deploy.tracing import trace

    model, sample, _ = _setup(config)
    for m in model.modules():  # spread BN so the spiking layers fire (fresh BN is silent)
        if isinstance(m, nn.BatchNorm2d) and m.running_var is not None:
            m.running_var.fill_(0.05)
    inputs = _graph_inputs(model, sample)
    graph = trace(model, inputs)
    out: dict[str, Any] = {}
    for threads, tag in ((2, ""), (1, "_1thread")):
        torch.set_num_threads(threads)
        for backend in BACKENDS:
            run(graph, inputs, backend=backend)  # warm-up
            start = time.perf_counter()
            result = run(graph, inputs, backend=backend)
            seconds = time.perf_counter() - start
            out[f"{backend}_seconds{tag}"] = seconds
            out[f"{backend}_events_per_s{tag}"] = result.total.ac / seconds
            out["ac"] = result.total.ac
    torch.set_num_threads(2)
    return out


CHILDREN = {"torch": child_torch, "dense": child_dense, "event": child_event}


def _spawn(kind: str, config: str) -> dict[str, Any]:
    cmd = [sys.executable, __file__, "--child", kind, "--config", config]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False, cwd=REPO)
    if proc.returncode != 0:
        raise SystemExit(f"child {kind} failed:\n{proc.stderr[-4000:]}")
    return dict(json.loads(proc.stdout.strip().splitlines()[-1]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--child", choices=sorted(CHILDREN))
    parser.add_argument("--config", default="official")
    parser.add_argument("--event-config", default="tiny")
    parser.add_argument("--skip-official", action="store_true", help="event throughput only")
    parser.add_argument(
        "--quick", action="store_true", help="dense vs torch on tiny (to iterate; not the goal)"
    )
    args = parser.parse_args()
    if args.quick:
        args.config = "tiny"
    torch.set_num_threads(2)
    if args.child:
        print(json.dumps(CHILDREN[args.child](args.config)))
        return
    fields: dict[str, Any] = {}
    if not args.skip_official:
        ref = _spawn("torch", args.config)
        dense = _spawn("dense", args.config)
        print(f"torch ({ref['weights']}): {ref['seconds']:.1f} s, peak {ref['peak_gib']:.2f} GiB")
        print(
            f"dense executor: {dense['seconds']:.1f} s, peak {dense['peak_gib']:.2f} GiB, "
            f"bitwise {dense['bitwise']}, {dense['ac']:.3e} AC, {dense['mac_dense']:.3e} MAC"
        )
        fields.update(
            dense_time_ratio=f"{dense['seconds'] / ref['seconds']:.3f}",
            dense_cpu_ratio=f"{dense['cpu_seconds'] / ref['cpu_seconds']:.3f}",
            dense_mem_ratio=f"{dense['peak_gib'] / ref['peak_gib']:.3f}",
            torch_s=f"{ref['seconds']:.1f}",
            dense_s=f"{dense['seconds']:.1f}",
            torch_peak_gib=f"{ref['peak_gib']:.2f}",
            dense_peak_gib=f"{dense['peak_gib']:.2f}",
            bitwise=dense["bitwise"],
        )
    ev = _spawn("event", args.event_config)
    print(
        f"{args.event_config}: event {ev['event_seconds']:.2f} s "
        f"({ev['event_events_per_s']:.3e} events/s), dense {ev['dense_seconds']:.2f} s, "
        f"{ev['ac']:.3e} events"
    )
    print(
        f"  with 1 thread: event {ev['event_seconds_1thread']:.2f} s "
        f"({ev['event_events_per_s_1thread']:.3e} events/s), "
        f"dense {ev['dense_seconds_1thread']:.2f} s"
    )
    fields.update(
        event_events_per_s=f"{ev['event_events_per_s']:.3e}",
        event_s=f"{ev['event_seconds']:.2f}",
        dense_tiny_events_per_s=f"{ev['dense_events_per_s']:.3e}",
        event_events_per_s_1thread=f"{ev['event_events_per_s_1thread']:.3e}",
    )
    print("RESULT " + " ".join(f"{k}={v}" for k, v in fields.items()))


if __name__ == "__main__":
    main()
