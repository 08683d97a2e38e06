"""The report model, its schema and its renderers, on a small hand-built report."""

from __future__ import annotations

import base64
import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from sad_deploy.report import (
    CompileReport,
    render_figures,
    render_html,
    render_markdown,
    report_schema,
    schema_json,
)
from sad_deploy.report.model import (
    Accounting,
    CoreTable,
    EnergySection,
    GraphSummary,
    LatencySection,
    LayerFlipRow,
    LayerRow,
    LoweringSection,
    ModelInfo,
    PlacementSection,
    PlanSection,
    ProfileInfo,
    QuantizationSection,
    SceneInfo,
    StageRecord,
)
from sad_deploy.report.plots import _mesh_image, _mesh_view

DOCS_SCHEMA = Path(__file__).resolve().parents[1] / "docs" / "report.schema.json"


def _accounting(method: str, total: float | None) -> Accounting:
    return Accounting(
        method=method,
        title=method,
        status="ok" if total is not None else "not available",
        reason=None if total is not None else "executor missing",
        total_mj=total,
        terms_mj={"mac": total} if total is not None else {},
        ops={},
        source="test",
    )


def _report(warnings: list[str] | None = None) -> CompileReport:
    traj = [[0.0, float(t), 0.0] for t in range(1, 4)]
    return CompileReport(
        tool_version="0",
        model=ModelInfo(
            name="t",
            config="c.yaml",
            weights=None,
            weights_sha256=None,
            trained=False,
            parameters=3,
        ),
        profile=ProfileInfo(name="p", description="d", sha256=None),
        scene=SceneInfo(source="synthetic seed 0", sha256=None, command="FORWARD"),
        warnings=warnings or [],
        stages=[StageRecord(name="trace", status="ok", detail="2 nodes")],
        graph=GraphSummary(
            nodes_traced=2,
            nodes=2,
            passes=["p"],
            params=1,
            param_values=4,
            op_histogram={"Conv2d": 1, "LIF": 1},
            inputs={"x": [1, 2]},
            outputs=["y"],
        ),
        lowering=LoweringSection(
            passes=["fold_batchnorm"],
            batchnorms_folded=1,
            spikes=1000,
            flipped=3,
            flip_fraction=0.003,
            worst_layer="lif|1",
            worst_layer_fraction=0.006,
            output_rel_error=0.25,
            worst_output="y",
            plan_l2_m=None,
            layers=[
                LayerFlipRow(node="lif|1", spikes=500, flipped=3),
                LayerFlipRow(node="lif2", spikes=500, flipped=0),
            ],
        ),
        quantization=QuantizationSection(
            status="not available", reason="missing", summary={}, layer_errors={}
        ),
        placement=PlacementSection(
            status="ok",
            reason=None,
            strategy="optimized",
            cores_used=2,
            chips_used=1,
            core_lower_bound=2,
            cores_per_chip=4,
            chip_shape=[1],
            host_groups=[],
            host_nodes=0,
            traffic={"packets": 1.0},
            cores=CoreTable(
                core=[0, 1],
                chip=[0, 0],
                tile_x=[0, 1],
                tile_y=[0, 0],
                neurons=[10, 20],
                slices=[1, 1],
                packets=None,
                synaptic_events=None,
            ),
            notes=[],
        ),
        energy=EnergySection(
            accountings=[
                _accounting("profile", None),
                _accounting("exact_45nm", None),
                _accounting("paper_formula", 0.5),
                _accounting("ann_counterpart", 2.0),
            ],
            values_used=[],
            excluded=[],
            mac_site=None,
        ),
        latency=LatencySection(
            status="not available",
            reason="executor missing",
            total_s=None,
            mode=None,
            breakdown_s={},
            per_step_s=[],
            critical_core=None,
            critical_core_chip=None,
            critical_core_xyz=None,
            tiles_used=None,
            values_used=[],
            notes=[],
        ),
        layers=[
            LayerRow(
                name="lif|1",
                op="LIF",
                input_kind="real",
                steps=4,
                shape=[1, 2],
                flops=0,
                input_rate=None,
                firing_rate=0.25,
                ac=None,
                mac_dense=None,
                mac_effective=None,
                energy_mj=None,
                energy_share=None,
                quant_error=None,
                on_host=False,
                source="m (f.py:1)",
            )
        ],
        plan=PlanSection(
            status="ok",
            reason=None,
            produced_by="test",
            command="FORWARD",
            candidates=3,
            selected_index=1,
            selected_traj=traj,
            final_traj=traj,
            gt_traj=traj,
            l2_final_m=0.0,
            bev_bounds=[[-4.0, 4.0, 1.0], [-4.0, 4.0, 1.0]],
        ),
        outputs_file="outputs.safetensors",
    )


def _outputs() -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return {
        "hdmap": torch.randn(1, 4, 8, 8, generator=g),
        "segmentation": torch.randn(1, 6, 2, 8, 8, generator=g),
    }


def test_json_round_trip_is_exact_and_deterministic() -> None:
    rep = _report(["RANDOM WEIGHTS: x"])
    text = rep.to_json()
    back = CompileReport.from_json(text)
    assert back == rep
    assert back.to_json() == text
    assert json.loads(text)["schema"] == "sad_deploy.report/1"


def test_report_rejects_unknown_fields() -> None:
    data = json.loads(_report().to_json())
    data["surprise"] = 1
    with pytest.raises(ValidationError):
        CompileReport.model_validate(data)


def test_schema_lists_every_section_and_the_docs_copy_is_current() -> None:
    schema = json.loads(schema_json())
    assert schema == report_schema()
    assert schema["$id"] == "sad_deploy.report/1"
    assert {"energy", "latency", "layers", "placement", "plan"} <= set(schema["required"])
    assert "schema" in schema["properties"]
    assert DOCS_SCHEMA.read_text() == schema_json(), "run scripts/gen_docs.py"


def test_markdown_shows_missing_numbers_as_missing_and_escapes_cells() -> None:
    md = render_markdown(_report(["RANDOM WEIGHTS: x"]), figures={"energy"})
    assert "> **WARNING: RANDOM WEIGHTS: x**" in md
    assert "| exact_45nm | n/a | executor missing |" in md
    assert "lif\\|1" in md
    assert "![Energy per plan: the four accountings](figures/energy.png)" in md
    assert "figures/mesh.png" not in md  # not rendered -> not linked


def test_markdown_reports_the_lowering_flips_per_layer() -> None:
    md = render_markdown(_report())
    assert (
        "Lowering (fold_batchnorm): 1 BatchNorms folded into the convs. Against the unfolded "
        "float graph on the scene, end to end: 3 of 1,000 spikes flipped (3.00e-03); 1 of 2 "
        "spiking layers flip, worst layer lif|1 (6.00e-03); real outputs up to 2.50e-01 "
        "relative (y); plan moved n/a."
    ) in md
    assert "| lif\\|1 | 500 | 3 | 6.00e-03 |" in md
    assert "| lif2 |" not in md  # only the layers that flip are tabled


def test_a_report_without_a_lowering_section_still_loads_and_renders() -> None:
    data = json.loads(_report().to_json())
    del data["lowering"]  # written before the lowering was measured
    old = CompileReport.model_validate(data)
    assert old.lowering is None
    assert "Lowering: not measured" in render_markdown(old)


def test_html_embeds_every_figure_as_a_decodable_png() -> None:
    figures = render_figures(_report(), _outputs())
    assert {"energy", "mesh", "firing", "bev"} <= set(figures)
    assert "latency" not in figures  # no per-step data
    page = render_html(_report(), figures)
    sources = re.findall(r'src="data:image/png;base64,([^"]+)"', page)
    assert len(sources) == len(figures)
    for data in sources:
        assert base64.b64decode(data)[:8] == b"\x89PNG\r\n\x1a\n"
    assert "http" not in page.split("<body>")[1]  # self-contained


def test_generated_docs_are_current() -> None:
    from tests.scripts_loader import load_script

    module = load_script("gen_docs")
    for doc, text in module.outputs().items():
        assert doc.read_text() == text, f"{doc} is stale: run scripts/gen_docs.py"
    assert "| `LIF` |" in (DOCS_SCHEMA.parent / "ir_ops.md").read_text()


def _cores_on(chips: int) -> CoreTable:
    """Two cores on two tiles of every chip, with 1 and 2 neurons."""
    n = 2 * chips
    return CoreTable(core=list(range(n)), chip=[i // 2 for i in range(n)],
                     tile_x=[i % 2 for i in range(n)], tile_y=[0] * n,
                     neurons=[1 + i % 2 for i in range(n)], slices=[1] * n, packets=None,
                     synaptic_events=None)  # fmt: skip


@pytest.mark.parametrize("chips", [4, 1100])
def test_mesh_picture_sums_tiles_or_whole_chips(chips: int) -> None:
    t = _cores_on(chips)
    layout, where, caption = _mesh_view(t, chips)
    img = _mesh_image(layout, where, t.neurons, chips)
    side = int(np.ceil(np.sqrt(chips)))
    if chips > 1024:  # one pixel per chip: its two tiles summed, no gaps
        assert caption == "each pixel one chip" and img.shape == (np.ceil(chips / side), side)
        assert np.nansum(img) == 3 * chips and set(np.unique(img[~np.isnan(img)])) == {3.0}
    else:  # a 2x1 block of tiles per chip, one gap row and column
        assert img.shape == (np.ceil(chips / side) * 2, side * 3)
        assert img[0, 0] == 1 and img[0, 1] == 2 and np.isnan(img[0, 2]) and np.isnan(img[1, 0])
