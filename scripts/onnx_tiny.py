"""The tiny model end to end in onnxruntime against torch, for both exported graphs.

    .venv/bin/python scripts/onnx_tiny.py

Uses the helpers of ``tests/test_export_onnx_sad.py`` (the same exports and runs as the tests)
and prints, per graph (``exact``: DEFAULT_PIPELINE, value-preserving; ``compiled``: BN folded
too): spikes flipped against the interpreter, BEV values that differ, the largest relative
error of a real output against the torch model, and whether the same candidate was selected.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import tests.test_export_onnx_sad as t
from sad_deploy.data.synthetic import collate

REAL_KEYS = (*t.FORWARD_KEYS, "costvolume", "final_traj")


def main() -> None:
    tiny = t.load_tiny()
    ref = t.torch_reference(tiny.model, t._scene_for_torch(collate([tiny.sample])))
    for name, passes in (("exact", t.EXACT_PASSES), ("compiled", t.COMPILED_PASSES)):
        run = t.build_run(tiny, passes)
        flips = t._spike_flips(run)
        spikes = sum(run.graph.meta(n).total_numel for n in flips)
        want = t._held(run.graph, run.graph.outputs[t.BEV], run.interpreted[t.BEV])
        bev = int(np.count_nonzero(run.got[t.BEV] != want))
        reals = max(t._relative_error(run.got[k][0], ref[k].numpy()) for k in REAL_KEYS)
        same = bool(np.array_equal(run.got["selected_traj"][0], ref["selected_traj"]))
        print(f"{name}: {sum(flips.values())} of {spikes:,} spikes flipped; BEV {bev} of "
              f"{want.size:,} values differ (max {t._bev_error(run):.1e} relative); real "
              f"outputs within {reals:.2e} of torch; same candidate selected: {same}")  # fmt: skip


if __name__ == "__main__":
    main()
