"""`sad-deploy` end to end on the tiny model (typer's CliRunner); one compile per module.

Tests that need a compiled artifact are marked slow: with the executor and the quantizer as
they are, one tiny compile for loihi2 takes minutes on the 2-core CI machine (execute ~130-300 s,
quantize ~30-60 s), far over this file's budget. Errors, help and profiles run fast.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from sad_deploy.cli import app
from sad_deploy.report import CompileReport, report_schema

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = Path("/usr/bin/chromium")
ARTIFACT_FILES = (
    "artifact.json",
    "config.yaml",
    "graph/graph.json",
    "graph/params.safetensors",
    "quantized/quantization.json",
    "quantized/graph/graph.json",
    "quantized/graph/params.safetensors",
    "placement.json",
    "outputs.safetensors",
    "report.json",
    "report.schema.json",
    "report.md",
    "report.html",
    "timings.json",
)

runner = CliRunner()


@pytest.fixture(autouse=True)
def _in_repo_root(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(ROOT)


@pytest.fixture(scope="module")
def artifact(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cli") / "build"
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(ROOT)
        result = runner.invoke(app, ["compile", "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out


@pytest.mark.slow
def test_compile_writes_every_artifact_file(artifact: Path) -> None:
    for name in ARTIFACT_FILES:
        assert (artifact / name).is_file(), name
    assert not [p for p in artifact.parent.iterdir() if p.name.startswith(".")]  # no temp dirs


@pytest.mark.slow
def test_report_json_validates_against_its_schema(artifact: Path) -> None:
    data = json.loads((artifact / "report.json").read_text())
    schema = json.loads((artifact / "report.schema.json").read_text())
    assert schema == report_schema()
    try:
        import jsonschema
    except ImportError:  # not installed here: pydantic validation is the schema's source
        report = CompileReport.model_validate(data)
    else:
        jsonschema.validate(data, schema)
        report = CompileReport.model_validate(data)
    assert report.model.trained and report.profile.name == "loihi2"
    methods = [a.method for a in report.energy.accountings]
    assert sorted(methods) == ["ann_counterpart", "exact_45nm", "paper_formula", "profile"]
    for a in report.energy.accountings:  # a number, or a reason and no number
        assert (a.total_mj is not None) == (a.status == "ok"), a
        assert a.total_mj is not None or a.reason
    # The default model spans several loihi2 chips, and nobody publishes what a chip-to-chip
    # hop costs: the profile figures are then stated lower bounds naming that term.
    prof = next(a for a in report.energy.accountings if a.method == "profile")
    lat = report.latency
    assert prof.total_mj is not None and prof.total_mj > 0 and lat.total_s is not None
    if report.placement.chips_used > 1:
        assert prof.lower_bound and any("hop_chip_pj" in e for e in report.energy.excluded)
        assert any("hop_chip_ns" in e for e in lat.excluded)
    assert any(s.name == "execute" and "integer numerics" in s.detail for s in report.stages)
    assert report.placement.cores_used == len(report.placement.cores.core)
    measured = report.placement.measured_traffic  # the executor's counts of this plan
    assert sum(report.placement.cores.packets or []) == measured["packets"] > 0
    if any("input-channel split" in n for n in report.placement.notes):
        assert 0 < measured["partial_sum_packets"] < measured["packets"]
    assert report.plan.status == "ok" and len(report.plan.final_traj) == 6
    assert any(r.firing_rate is not None for r in report.layers)


@pytest.mark.slow
def test_compile_is_deterministic(artifact: Path, tmp_path: Path) -> None:
    again = tmp_path / "again"
    result = runner.invoke(app, ["compile", "models/tiny", "--profile", "loihi2", "-o", str(again)])
    assert result.exit_code == 0, result.output
    assert (again / "report.json").read_bytes() == (artifact / "report.json").read_bytes()
    assert "wall" not in (artifact / "report.json").read_text()


@pytest.mark.slow
def test_run_prints_plan_energy_and_latency(artifact: Path) -> None:
    result = runner.invoke(app, ["run", str(artifact)])
    assert result.exit_code == 0, result.output
    assert "plan (" in result.output
    for method in ("profile", "exact_45nm", "paper_formula", "ann_counterpart"):
        assert f"energy [{method}]" in result.output
    assert "latency:" in result.output


@pytest.mark.slow
def test_report_rerenders_from_report_json(artifact: Path) -> None:
    (artifact / "report.md").unlink()
    result = runner.invoke(app, ["report", str(artifact)])
    assert result.exit_code == 0, result.output
    md = (artifact / "report.md").read_text()
    assert "## Energy per plan" in md and "## Per layer" in md


@pytest.mark.slow
def test_inspect_artifact_shows_the_ir_and_layers(artifact: Path) -> None:
    result = runner.invoke(app, ["inspect", str(artifact)])
    assert result.exit_code == 0, result.output
    assert "= Conv2d(" in result.output and "FLOPs" in result.output


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["nir", "onnx"])
def test_export_of_an_artifact(artifact: Path, tmp_path: Path, fmt: str) -> None:
    out = tmp_path / f"m.{fmt}"
    result = runner.invoke(app, ["export", fmt, str(artifact), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.is_file() and out.stat().st_size > 0


def test_profiles_commands() -> None:
    listed = runner.invoke(app, ["profiles", "list"])
    assert listed.exit_code == 0 and "loihi2" in listed.output
    shown = runner.invoke(app, ["profiles", "show", "loihi2"])
    assert shown.exit_code == 0 and "name: loihi2" in shown.output
    ok = runner.invoke(app, ["profiles", "validate", str(ROOT / "hwprofiles" / "loihi1.yaml")])
    assert ok.exit_code == 0, ok.output


def test_profiles_validate_reports_one_line_per_problem(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("schema_version: 1\nname: bad\nchip: {cores: -3}\n")
    result = runner.invoke(app, ["profiles", "validate", str(bad), str(tmp_path / "none.yaml")])
    assert result.exit_code == 2
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) >= 2 and all(ln.startswith(str(tmp_path)) for ln in lines)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["compile", "no/such/model"], "neither a model directory"),
        (["compile", "--profile", "no-such-chip"], "unknown hardware profile"),
        (["run", "no/such/artifact"], "sad-deploy compile"),
        (["compile", "--weights", "models/tiny/config.yaml"], "weights"),
    ],
)
def test_user_errors_print_one_line_and_exit_2(args: list[str], needle: str) -> None:
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    errors = [ln for ln in result.output.splitlines() if ln.startswith("error: ")]
    assert len(errors) == 1 and needle in errors[0], result.output
    assert "Traceback" not in result.output


def test_help_of_every_command_and_python_m() -> None:
    for cmd in ("compile", "run", "report", "inspect", "export", "train", "eval", "profiles"):
        result = runner.invoke(app, [cmd, "--help"])
        assert result.exit_code == 0 and "Usage" in result.output, cmd
    proc = subprocess.run(
        [sys.executable, "-m", "sad_deploy", "--help"], capture_output=True, text=True, check=False
    )
    assert proc.returncode == 0 and "compile" in proc.stdout


@pytest.mark.slow
def test_report_html_renders_its_figures_in_chromium(artifact: Path, tmp_path: Path) -> None:
    if not CHROMIUM.is_file():
        pytest.skip("/usr/bin/chromium is missing (apt-get install -y chromium)")
    page = (artifact / "report.html").resolve()
    shot = tmp_path / "out.png"
    flags = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        f"--user-data-dir={tmp_path / 'profile'}",
    ]
    check = (
        "<script>window.onload=()=>{const i=[...document.images];document.title="
        "'decoded:'+i.filter(x=>x.complete&&x.naturalWidth>0).length+'/'+i.length}</script>"
    )
    probe = tmp_path / "probe.html"
    probe.write_text(page.read_text().replace("</body>", check + "</body>"))
    dom = subprocess.run(
        [str(CHROMIUM), *flags, "--dump-dom", probe.as_uri()],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    n_images = page.read_text().count("<img ")
    assert n_images >= 4
    assert f"<title>decoded:{n_images}/{n_images}</title>" in dom.stdout, dom.stderr[-2000:]
    subprocess.run(
        [str(CHROMIUM), *flags, f"--screenshot={shot}", "--window-size=1200,3000", page.as_uri()],
        capture_output=True,
        timeout=60,
        check=False,
    )
    from matplotlib.image import imread

    pixels = imread(str(shot))
    assert pixels.std() > 0.05  # not a blank page


def test_partition_error_exits_2_with_its_message(tmp_path: Path) -> None:
    prof = tmp_path / "loihi1-one-chip.yaml"
    prof.write_text(
        "schema_version: 1\nname: loihi1-one-chip\ninherits: loihi1\n"
        "system:\n  max_chips: {v: 1, kind: est, src: D18}\n"
    )
    out = tmp_path / "b"
    result = runner.invoke(app, ["compile", "--profile", str(prof), "-o", str(out)])
    assert result.exit_code == 2, result.output
    errors = [ln for ln in result.output.splitlines() if ln.startswith("error: ")]
    assert len(errors) == 1 and "chip" in errors[0], result.output
    assert not out.exists()


def test_chips_option_fails_fast_at_the_fit_stage(tmp_path: Path) -> None:
    out = tmp_path / "b"
    result = runner.invoke(app, ["compile", "--chips", "1", "-o", str(out)])
    assert result.exit_code == 2, result.output
    errors = [ln for ln in result.output.splitlines() if ln.startswith("error: ")]
    assert len(errors) == 1 and "needs at least" in errors[0], result.output
    assert not out.exists()


def test_out_of_memory_prints_one_line_and_exits_3(monkeypatch: pytest.MonkeyPatch) -> None:
    import sad_deploy.pipeline as pipeline

    def oom(*args: object, **kwargs: object) -> None:
        raise RuntimeError(
            "[enforce fail at alloc_cpu.cpp:127] err == 0. DefaultCPUAllocator: can't allocate "
            "memory: you tried to allocate 26754416640 bytes. Error code 12"
        )

    monkeypatch.setattr(pipeline, "compile_to", oom)  # the CLI imports it when it runs
    result = runner.invoke(app, ["compile", "--out", "unused"])
    assert result.exit_code == 3
    assert "error: out of memory" in result.output and "Traceback" not in result.output
