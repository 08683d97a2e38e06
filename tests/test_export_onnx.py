"""ONNX export: onnx.checker accepts the models and onnxruntime matches the IR interpreter."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from sad_deploy.errors import ExportError
from sad_deploy.export import ExportReport, export_onnx, to_onnx
from sad_deploy.interpret import interpret
from sad_deploy.ir import (
    LIF,
    BEVSplat,
    Graph,
    GraphBuilder,
    LIFMembrane,
    MeanT,
    TensorMeta,
    TrajectoryCost,
    TrajectorySelect,
    examples,
)


def _feeds(graph: Graph, seed: int = 0) -> dict[str, np.ndarray]:
    """Random inputs in the ONNX layout (steps, *shape)."""
    rng = np.random.default_rng(seed)
    return {
        i.name: (rng.standard_normal((i.meta.steps, *i.meta.shape)) * 2).astype(i.meta.dtype)
        for i in graph.inputs
    }


def _interpret(
    graph: Graph, feeds: dict[str, np.ndarray], record: list[str]
) -> dict[str, np.ndarray]:
    """Interpreter results in the ONNX layout, outputs and recorded values alike."""
    ins = {k: torch.from_numpy(v[0] if graph.meta(k).steps == 1 else v) for k, v in feeds.items()}
    out = interpret(graph, ins, record=record)
    held = {}
    for key, value in out.items():
        name = key[1:] if key.startswith("%") else graph.outputs[key]
        held[key] = (value.unsqueeze(0) if graph.meta(name).steps == 1 else value).numpy()
    return held


def _run_both(graph: Graph) -> tuple[ExportReport, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Export, run onnxruntime (cut values fed from the interpreter) and the interpreter."""
    model, report = to_onnx(graph)
    onnx.checker.check_model(model, full_check=True)
    feeds = _feeds(graph)
    ref = _interpret(graph, feeds, report.boundary_inputs)
    ort_in = {k: v for k, v in feeds.items() if k in report.inputs}
    ort_in.update({n: ref[f"%{n}"] for n in report.boundary_inputs})
    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    got = dict(zip([o.name for o in sess.get_outputs()], sess.run(None, ort_in), strict=True))
    return report, got, ref


def _assert_match(graph: Graph, got: dict[str, np.ndarray], ref: dict[str, np.ndarray]) -> None:
    for key, value in graph.outputs.items():
        a, b = got[key], ref[key]
        assert a.shape == b.shape and a.dtype == b.dtype, key
        if graph.meta(value).kind == "spike":
            np.testing.assert_array_equal(a, b, err_msg=key)
        else:
            scale = max(float(np.abs(b).max()), 1e-12)
            assert float(np.abs(a.astype(np.float64) - b).max()) <= 1e-4 * scale, key


def test_conv_bn_lif_matches_interpreter_with_identical_spikes() -> None:
    graph = examples.conv_bn_lif_graph(steps=4)
    graph = graph.evolve(outputs={**graph.outputs, "spikes": "lif1"})
    report, got, ref = _run_both(graph)
    assert report.cut == [] and report.inputs == {"x": [4, 1, 2, 6, 6]}
    assert got["spikes"].any() and not got["spikes"].all()  # the test exercises both outcomes
    _assert_match(graph, got, ref)


def test_every_op_graph_exports_whole() -> None:
    graph = examples.every_op_graph()
    report, got, ref = _run_both(graph)
    assert report.cut == [] and report.boundary_inputs == report.boundary_outputs == []
    assert "left out: nothing" in report.summary()
    _assert_match(graph, got, ref)


def _rotation_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _splat_case(
    b: int, s: int, n: int, pinhole: bool, seed: int = 3
) -> tuple[Graph, dict[str, np.ndarray]]:
    """One BEVSplat read straight from the inputs, and scenes for it (in the ONNX layout).

    3 depths x 3 x 4 pixels per camera on an 8 x 8 grid of 1 m: the far depth falls outside
    the grid, the near ones put many points in one voxel (the sums' order matters), and the
    ego motions rotate, so frames are warped through cos/sin.
    """
    rng = np.random.default_rng(seed)
    u, v = np.meshgrid(np.linspace(0.0, 7.0, 4), np.linspace(0.0, 5.0, 3), indexing="xy")
    depth = np.array([1.5, 3.0, 6.5])[:, None, None]
    frustum = np.stack(np.broadcast_arrays(u[None], v[None], depth), -1).astype(np.float32)
    gb = GraphBuilder()
    gb.param("frustum", frustum)
    metas = {
        "feats": (b * s * n, 3, 3, 3, 4),
        "intrinsics": (b, s, n, 3, 3),
        "extrinsics": (b, s, n, 4, 4),
        "egomotion": (b, s, 6),
    }
    names = [gb.input(k, TensorMeta(v, "float32", "real")) for k, v in metas.items()]
    bound = (-4.0, 4.0, 1.0)
    op = BEVSplat(frustum="frustum", x_bound=bound, y_bound=bound, n_frames=s, n_cams=n)
    gb.output("bev", gb.add("splat", op, names))
    k = np.zeros((b, s, n, 3, 3))
    k[..., 0, 0], k[..., 1, 1] = rng.uniform(3.0, 5.0, (2, b, s, n))
    k[..., 0, 2], k[..., 1, 2], k[..., 2, 2] = 3.5, 2.5, 1.0
    if not pinhole:  # skew and a full last row: Gauss-Jordan with real pivoting
        k += rng.normal(0.0, 0.3, k.shape)
    cam_axes = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    e = np.zeros((b, s, n, 4, 4))
    e[..., :3, :3] = [_rotation_z(2 * np.pi * i / n) @ cam_axes for i in range(n)]
    e[..., :3, 3], e[..., 3, 3] = rng.normal(0.0, 0.5, (b, s, n, 3)), 1.0
    ego = np.concatenate([rng.normal(0.0, 1.0, (b, s, 3)), rng.normal(0.0, 0.2, (b, s, 3))], -1)
    values = [rng.standard_normal(metas["feats"]), k, e, ego]
    return gb.build(), {m: x.astype(np.float32)[None] for m, x in zip(metas, values, strict=True)}


def _splat_outputs(graph: Graph, feeds: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    model, report = to_onnx(graph)
    assert report.cut == []
    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    (got,) = sess.run(["bev"], feeds)
    ref = interpret(graph, {k: torch.from_numpy(v[0]) for k, v in feeds.items()})
    return got[0], ref["bev"].numpy()


@pytest.mark.parametrize(("b", "s", "n"), [(1, 1, 2), (2, 3, 3)])
def test_bev_splat_on_pinhole_cameras_is_bitwise_the_kernel(b: int, s: int, n: int) -> None:
    got, want = _splat_outputs(*_splat_case(b, s, n, pinhole=True))
    filled = (want != 0).any(axis=2)  # (B, S, X, Y) voxels that received a point
    assert 0 < filled.sum() < filled.size  # points inside the grid, and cells left empty
    np.testing.assert_array_equal(got, want)


def test_bev_splat_on_general_intrinsics_is_within_float_rounding() -> None:
    """K^-1 of a general matrix may differ from MKL's in the last bit; the cells stay put."""
    got, want = _splat_outputs(*_splat_case(2, 3, 3, pinhole=False))
    assert (want != 0).any()
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)


def test_a_node_without_a_lowering_is_cut_and_named() -> None:
    """A BEVSplat over two z cells has no lowering: the graph is cut around it."""
    graph, _ = _splat_case(1, 1, 2, pinhole=True)
    node = graph.nodes[0]
    two_cells = replace(node, op=replace(node.op, z_bound=(-10.0, 10.0, 10.0)))
    meta = TensorMeta((1, 1, 6, 8, 8), "float32", "real")
    graph = graph.evolve(nodes=(replace(two_cells, meta=meta),))
    model, report = to_onnx(graph)
    assert [(c.name, c.op_type) for c in report.cut] == [("splat", "BEVSplat")]
    assert "2 z cells" in report.cut[0].reason and report.boundary_inputs == ["splat"]
    assert "left out 1 IR nodes:" in report.summary()
    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    host = np.ones((1, *meta.shape), np.float32)  # what a host computes between two runs
    np.testing.assert_array_equal(sess.run(["bev"], {"splat": host})[0], host)


def _cost_graph(m: int = 64, t: int = 6) -> Graph:
    """TrajectoryCost + TrajectorySelect straight from the inputs (a 40 x 40 grid of 1 m)."""
    b = GraphBuilder()
    ins = {
        "trajs": (1, m, t, 2),
        "volume": (1, t, 40, 40),
        "divider": (1, 40, 40),
        "drivable": (1, 40, 40),
        "target": (1, 2),
    }
    names = {k: b.input(k, TensorMeta(s, "float32", "real")) for k, s in ins.items()}
    occupancy = b.input("occupancy", TensorMeta((1, t, 40, 40), "bool", "real"))
    bound = (-20.0, 20.0, 1.0)
    op = TrajectoryCost(x_bound=bound, y_bound=bound)
    order = [names["trajs"], names["volume"], occupancy, names["divider"], names["drivable"]]
    cost = b.add("cost", op, [*order, names["target"]])
    b.output("cost", cost)
    b.output("best", b.add("best", TrajectorySelect(), [names["trajs"], cost]))
    return b.build()


def _cost_feeds(graph: Graph, target: tuple[float, float]) -> dict[str, np.ndarray]:
    """Candidates that cross the map, divider lines, a drivable band and sparse occupancy."""
    rng = np.random.default_rng(5)
    m, t = graph.meta("trajs").shape[1:3]
    heading = rng.uniform(-0.6, 0.6, (1, m, 1))
    speed = rng.uniform(0.5, 6.0, (1, m, 1)) * np.arange(1, t + 1)
    trajs = np.stack([np.sin(heading) * speed, np.cos(heading) * speed], -1)
    trajs = (trajs + rng.standard_normal(trajs.shape) * 0.8).astype(np.float32)  # jerky: comfort
    grid = rng.uniform(0, 1, (1, 40, 40)).astype(np.float32)
    divider = np.where(np.arange(40)[None, None, :] % 7 == 0, 0.9, 0.2) * grid
    return {
        "trajs": trajs[None],
        "volume": (rng.standard_normal((1, 1, t, 40, 40)) * 300).astype(np.float32),
        "occupancy": (rng.uniform(0, 1, (1, 1, t, 40, 40)) < 0.08)[:, :],
        "divider": divider.astype(np.float32)[None],
        "drivable": (0.3 + grid * 0.5)[None],
        "target": np.array([[target]], np.float32),
    }


@pytest.mark.parametrize("target", [(0.0, 0.0), (3.0, 12.0)])
def test_trajectory_cost_lowers_to_onnx_with_the_models_plan(target: tuple[float, float]) -> None:
    graph = _cost_graph()
    model, report = to_onnx(graph)
    assert report.cut == []
    feeds = _cost_feeds(graph, target)
    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    got = dict(zip(["cost", "best"], sess.run(["cost", "best"], feeds), strict=True))
    ins = {k: torch.from_numpy(v[0]) for k, v in feeds.items()}
    ref = interpret(graph, ins)
    want = ref["cost"].numpy()
    assert np.ptp(want) > 10  # the candidates' costs differ: the terms are exercised
    np.testing.assert_allclose(got["cost"][0], want, rtol=1e-6, atol=1e-5)
    np.testing.assert_array_equal(got["best"][0], ref["best"].numpy())


def _lif_graph(op: LIF, with_v0: bool) -> Graph:
    """LIF and its membrane read straight from the input, so ONNX and torch see equal inputs."""
    b = GraphBuilder()
    x = b.input("x", TensorMeta((2, 4, 5, 5), "float32", "real", 6))
    ins = [x]
    if with_v0:
        ins.append(b.input("v0", TensorMeta((2, 4, 5, 5), "float32", "real")))
    b.output("spikes", b.add("lif", op, ins))
    fields = {f: getattr(op, f) for f in ("tau", "v_threshold", "v_reset", "decay_input")}
    b.output("membrane", b.add("mem", LIFMembrane(**fields), ins))
    b.output("rate", b.add("rate", MeanT(), ["lif"]))
    return b.build()


@pytest.mark.parametrize(
    ("op", "with_v0"),
    [
        (LIF(), False),
        (LIF(tau=3.0, v_threshold=0.3), True),
        (LIF(v_reset=None), False),
        (LIF(tau=1.7, v_reset=-0.2, decay_input=False), True),
    ],
)
def test_lif_variants_unroll_with_the_interpreters_arithmetic(op: LIF, with_v0: bool) -> None:
    graph = _lif_graph(op, with_v0)
    _, got, ref = _run_both(graph)
    assert got["spikes"].any()
    _assert_match(graph, got, ref)
    np.testing.assert_array_equal(got["membrane"], ref["membrane"])  # same op order: bitwise


def test_export_onnx_writes_a_file_onnxruntime_loads(tmp_path: Path) -> None:
    graph = examples.conv_bn_lif_graph(steps=2)
    report = export_onnx(graph, tmp_path / "model.onnx", opset=20)
    assert report.path == str(tmp_path / "model.onnx") and report.opset == 20
    sess = ort.InferenceSession(report.path, providers=["CPUExecutionProvider"])
    (out,) = sess.run(["rate"], _feeds(graph))
    assert out.shape == (1, 1, 2, 6, 6)


def test_unsupported_opset_is_refused() -> None:
    with pytest.raises(ExportError, match="opset 13"):
        to_onnx(examples.conv_bn_lif_graph(), opset=13)
