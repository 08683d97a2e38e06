"""ONNX export of the full official SAD model, run by onnxruntime against the interpreter.

Run: ``.venv/bin/python bench/export_onnx.py [--threads 2]``. Random-init weights with BN
spread (running_var 0.05, so that the spiking layers fire), the compiled graph
(DEFAULT_PIPELINE then BN folded) and a synthetic scene. Prints the export's size, onnxruntime's
and the interpreter's time on the same inputs in the same process (ratio), onnxruntime's peak
memory, and how far its outputs are from the interpreter's. Ends with
``RESULT onnx_nodes=... ort_s=... interpret_s=... ort_vs_interpret=... max_rel_error=...``.
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch
from torch import nn

from sad_deploy.denormals import flushed_denormals
from sad_deploy.export import export_onnx
from sad_deploy.interpret import interpret
from sad_deploy.passes import DEFAULT_PIPELINE, DEPLOY_LOWERING, run_passes
from sad_deploy.pipeline.inputs import graph_inputs
from sad_deploy.pipeline.model import synthetic_scene
from sad_deploy.sad import build_model
from sad_deploy.tracing import example_inputs, trace


def _peak_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


def _model() -> nn.Module:
    torch.manual_seed(0)
    model = build_model("official").eval()
    model.encoder_chunk = None
    for m in model.modules():  # fresh BN is silent: spread it so that spikes flow
        if isinstance(m, nn.BatchNorm2d) and m.running_var is not None:
            m.running_var.fill_(0.05)
    return model


@flushed_denormals()
def main(threads: int) -> None:
    """Export, run both, print the comparison and the RESULT line."""
    torch.set_num_threads(threads)
    model = _model()
    passes = (*DEFAULT_PIPELINE, *DEPLOY_LOWERING)
    graph = run_passes(trace(model, example_inputs(model.cfg)), passes)
    inputs = graph_inputs(graph, synthetic_scene(model.cfg, 0), model.cfg)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "official.onnx"
        start = time.perf_counter()
        report = export_onnx(graph, path)
        export_s = time.perf_counter() - start
        size_mb = path.stat().st_size / 1e6
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    feeds = {i.name: inputs[i.name].reshape(i.shape).numpy() for i in session.get_inputs()}
    start = time.perf_counter()
    got = session.run(None, feeds)
    ort_s, ort_peak = time.perf_counter() - start, _peak_gib()
    start = time.perf_counter()
    ref = interpret(graph, inputs)
    interpret_s = time.perf_counter() - start
    worst = 0.0
    for out, value in zip(session.get_outputs(), got, strict=True):
        want = ref[out.name].reshape(value.shape).numpy().astype(np.float64)
        err = float(np.abs(value - want).max() / max(float(np.abs(want).max()), 1e-12))
        differ = int((value != want).sum())
        print(f"{out.name}: {differ} of {want.size} values differ, max relative error {err:.2e}")
        worst = max(worst, err)
    by_name = dict(zip((o.name for o in session.get_outputs()), got, strict=True))
    same = bool((by_name["selected_index"].ravel() == ref["selected_index"].numpy().ravel()).all())
    print(f"export: {report.onnx_nodes} nodes, {size_mb:.1f} MB in {export_s:.1f} s; cut: "
          f"{report.cut or 'nothing'}; onnxruntime {ort_s:.1f} s (peak {ort_peak:.2f} GiB), "
          f"interpreter {interpret_s:.1f} s, {threads} threads")  # fmt: skip
    print(f"RESULT onnx_nodes={report.onnx_nodes} size_mb={size_mb:.1f} ort_s={ort_s:.1f} "
          f"interpret_s={interpret_s:.1f} ort_vs_interpret={ort_s / interpret_s:.3f} "
          f"ort_peak_gib={ort_peak:.2f} max_rel_error={worst:.2e} "
          f"same_selection={same}")  # fmt: skip


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    main(parser.parse_args().threads)
