"""A saved and reloaded quantized graph runs bit for bit like the original."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from sad_deploy.errors import ArtifactError
from sad_deploy.executor import run
from sad_deploy.hwprofile import load_profile
from sad_deploy.quantize import load_quantized, quantize_graph, save_quantized
from tests.test_executor_helpers import two_layer_graph


@pytest.mark.parametrize("name", ["loihi2", "loihi1", "abstract-45nm"])
def test_round_trip_preserves_specs_and_integer_outputs(name: str, tmp_path: Path) -> None:
    graph = two_layer_graph(size=12)
    x = torch.randn(3, 1, 2, 12, 12, generator=torch.Generator().manual_seed(3)) * 2
    qgraph = quantize_graph(graph, load_profile(name), [{"x": x}])
    back = load_quantized(save_quantized(qgraph, tmp_path / "q"))
    assert back.numerics == qgraph.numerics
    assert dict(back.specs) == dict(qgraph.specs)
    assert dict(back.groups) == dict(qgraph.groups)
    assert dict(back.conversions) == dict(qgraph.conversions)
    assert (back.host_groups, back.notes) == (qgraph.host_groups, qgraph.notes)
    want, got = run(qgraph, {"x": x}), run(back, {"x": x})
    for key, value in want.outputs.items():
        assert torch.equal(got.outputs[key], value), key
    assert got.counts.cells == want.counts.cells


def test_foreign_or_missing_spec_is_an_artifact_error(tmp_path: Path) -> None:
    with pytest.raises(ArtifactError, match="cannot read the quantization spec"):
        load_quantized(tmp_path)
    graph = two_layer_graph(size=8)
    x = torch.ones(3, 1, 2, 8, 8)
    out = save_quantized(quantize_graph(graph, load_profile("loihi2"), [{"x": x}]), tmp_path / "q")
    doc = json.loads((out / "quantization.json").read_text())
    doc["specs"] = {"n": {"__type__": "Mystery"}}
    (out / "quantization.json").write_text(json.dumps(doc))
    with pytest.raises(ArtifactError, match="unknown record type 'Mystery'"):
        load_quantized(out)
