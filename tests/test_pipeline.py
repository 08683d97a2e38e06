"""Unit tests of the pipeline's pieces (no full compile: that is tests/test_cli.py)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
import torch

from sad_deploy.errors import ArtifactError, ConfigError
from sad_deploy.interpret import interpret
from sad_deploy.ir.examples import conv_bn_lif_graph
from sad_deploy.pipeline import (
    calibrate,
    dense_flops,
    first_layers,
    open_artifact,
    resolve_model,
    total_flops,
)
from sad_deploy.pipeline.artifact import write_atomically
from sad_deploy.pipeline.layers import paper_records


def test_dense_flops_of_a_conv_counts_every_product_and_step() -> None:
    g = conv_bn_lif_graph(steps=4)
    conv1 = g.node("conv1")
    # out (1, 2, 6, 6) per step, fan-in 2 * 3 * 3, four steps
    assert dense_flops(g, conv1) == 72 * 18 * 4
    assert total_flops(g) == 2 * 72 * 18 * 4


def test_first_layers_are_the_synapse_ops_with_no_synapse_upstream() -> None:
    assert first_layers(conv_bn_lif_graph()) == {"conv1"}


def test_calibration_rates_match_the_interpreter() -> None:
    g = conv_bn_lif_graph(steps=4)
    x = torch.randn(4, 1, 2, 6, 6, generator=torch.Generator().manual_seed(0))
    calib = calibrate(g, {"x": x})
    ref = interpret(g, {"x": x}, record=["lif1"])
    assert torch.equal(calib.outputs["rate"], ref["rate"])
    assert calib.firing_rates["lif1"] == pytest.approx(float(ref["%lif1"].mean()))
    assert calib.input_rates["conv2"] == pytest.approx(float((ref["%lif1"] != 0).double().mean()))
    assert calib.input_rates["conv1"] == 1.0  # a gaussian input has no zeros
    records = paper_records(g, calib.input_rates)
    assert [r.is_first_layer for r in records] == [True, False]
    assert records[1].input_firing_rate == calib.input_rates["conv2"]


def test_resolve_model_default_and_errors(tmp_path: Path) -> None:
    src = resolve_model()
    assert src.config.name == "config.yaml" and src.config.parent.name == "tiny"
    with pytest.raises(ConfigError, match="neither a model directory"):
        resolve_model("no-such-model")
    with pytest.raises(ConfigError, match=r"has no config\.yaml"):
        resolve_model(tmp_path)
    with pytest.raises(ConfigError, match=r"weights file .* does not exist"):
        resolve_model(None, tmp_path / "missing.safetensors")


def test_atomic_write_leaves_nothing_when_interrupted(tmp_path: Path) -> None:
    out = tmp_path / "art"

    def fail(d: Path) -> None:
        (d / "half.json").write_text("{")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_atomically(out, fail)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_atomic_write_replaces_an_artifact_but_not_other_directories(tmp_path: Path) -> None:
    out = tmp_path / "art"

    def manifest(text: str) -> Callable[[Path], None]:
        def fill(d: Path) -> None:
            (d / "artifact.json").write_text(text)

        return fill

    write_atomically(out, manifest("{}"))
    write_atomically(out, manifest('{"v": 2}'))
    assert (out / "artifact.json").read_text() == '{"v": 2}'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["art"]
    other = tmp_path / "mine"
    other.mkdir()
    (other / "keep.txt").write_text("x")
    with pytest.raises(ArtifactError, match="not a sad-deploy artifact"):
        write_atomically(other, lambda d: None)
    assert (other / "keep.txt").read_text() == "x"


def test_open_artifact_says_what_to_run(tmp_path: Path) -> None:
    with pytest.raises(ArtifactError, match="sad-deploy compile"):
        open_artifact(tmp_path / "nothing")
    with pytest.raises(ArtifactError, match="not a sad-deploy artifact"):
        open_artifact(tmp_path)
