"""ONNX export of the reduced-size official SAD (official architecture and widths; slow).

The official architecture has layers the tiny config does not exercise at these widths (its
encoder stages, ASPP rates, 64-channel BEV, the 1800-candidate planner). Teacher forced (each
spiking layer fed the interpreter's upstream spikes), onnxruntime must flip no more than 1e-6
of the spikes itself and match every real output within 1e-4 relative, with nothing cut.
"""

from __future__ import annotations

import onnx
import pytest

from sad_deploy.pipeline.model import synthetic_scene
from sad_deploy.sad import SAD
from tests.test_export_onnx_sad import (
    COMPILED_PASSES,
    Tiny,
    _assert_reals_match,
    _spike_flips,
    build_run,
)
from tests.test_passes_official import reduced

pytestmark = pytest.mark.slow
__all__ = ["reduced"]  # the module fixture, shared with test_passes_official


def test_reduced_official_exports_and_runs_teacher_forced(reduced: SAD) -> None:
    reduced.encoder_chunk = None  # the graph encodes all images as one batch
    run = build_run(Tiny(reduced, synthetic_scene(reduced.cfg, 0)), COMPILED_PASSES, "spikes")
    onnx.checker.check_model(run.model, full_check=True)
    assert run.report.cut == [] and run.report.dropped_inputs == []
    assert {n.domain for n in run.model.graph.node} <= {""}
    flips = _spike_flips(run)
    total = sum(run.graph.meta(n).total_numel for n in flips)
    assert len(flips) > 100 and sum(flips.values()) <= 1e-6 * total, flips
    fired = sum(bool(run.interpreted["spike:" + n].any()) for n in flips)
    assert fired > len(flips) // 2  # the comparison is not between silent layers
    _assert_reals_match(run)
