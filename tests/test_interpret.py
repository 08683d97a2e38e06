"""The reference interpreter: kernel coverage, bitwise agreement with the torch model, errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from sad_deploy.errors import ExecutionError, UnsupportedOpError
from sad_deploy.interpret import compare_outputs, interpret
from sad_deploy.ir import (
    ALL_OPS,
    LIF,
    BatchNorm,
    BEVSplat,
    Conv2d,
    EgoPoseChannels,
    Graph,
    GraphBuilder,
    LIFMembrane,
    MeanT,
    OuterProduct,
    RepeatT,
    Select,
    Slice,
    Softmax,
    TemporalFusion,
    TensorMeta,
    TimeFromAxis,
    TimeToAxis,
    TrajectoryCost,
    TrajectorySelect,
)
from sad_deploy.ir.examples import conv_bn_lif_graph, every_op_graph
from sad_deploy.kernels import KERNELS, supported_ops
from sad_deploy.sad import bev_grid
from sad_deploy.sad import cost as sad_cost
from sad_deploy.sad.config import LiftConfig
from sad_deploy.sad.geometry import bev_parameters
from sad_deploy.sad.layers import SeqToANN, seq_to_batch
from sad_deploy.sad.liftsplat import (
    egomotion_channels,
    frustum_to_ego,
    lift_features,
    splat_sequence,
)
from sad_deploy.sad.neurons import MultiStepLIF

F32 = "float32"


def random_inputs(graph: Graph, seed: int = 0, scale: float = 1.0) -> dict[str, torch.Tensor]:
    """Random float inputs in the interpreter's external layout (camera matrices sensible)."""
    gen = torch.Generator().manual_seed(seed)
    out = {}
    for i in graph.inputs:
        shape = i.meta.shape if i.meta.steps == 1 else (i.meta.steps, *i.meta.shape)
        out[i.name] = torch.randn(shape, generator=gen) * scale
    if "intrinsics" in out:
        k = torch.tensor([[4.0, 0.0, 4.0], [0.0, 4.0, 4.0], [0.0, 0.0, 1.0]])
        out["intrinsics"] = k.expand(out["intrinsics"].shape).contiguous()
    if "extrinsics" in out:
        out["extrinsics"] = torch.eye(4).expand(out["extrinsics"].shape).contiguous()
    return out


def test_kernel_table_covers_every_op() -> None:
    assert set(KERNELS) == set(ALL_OPS)
    assert len(supported_ops()) == 43


def test_every_op_graph_runs_every_kernel() -> None:
    g = every_op_graph()
    assert {type(n.op) for n in g} == set(ALL_OPS)
    out = interpret(g, random_inputs(g), record="all")
    assert set(g.outputs) <= set(out)
    for node in g:
        value = out[f"%{node.name}"]
        want = node.meta.shape if node.meta.steps == 1 else (node.meta.steps, *node.meta.shape)
        assert tuple(value.shape) == want, node.name
        if value.is_floating_point():
            assert torch.isfinite(value).all(), node.name
        if node.meta.kind == "spike":
            assert set(value.unique().tolist()) <= {0.0, 1.0}, node.name
    # Deterministic: a second run is bitwise equal.
    assert compare_outputs(out, interpret(g, random_inputs(g), record="all"), g).identical


def test_missing_kernel_names_op_node_source_and_supported() -> None:
    g = conv_bn_lif_graph()
    table = {k: v for k, v in KERNELS.items() if k is not Conv2d}
    with pytest.raises(UnsupportedOpError) as err:
        interpret(g, random_inputs(g), kernels=table)
    msg = str(err.value)
    assert "Conv2d" in msg and "%conv1" in msg and "model.py:10" in msg
    assert "supported: " in msg and "LIF" in msg


def test_input_checks() -> None:
    g = conv_bn_lif_graph(steps=4)
    good = random_inputs(g)
    with pytest.raises(ExecutionError, match="missing"):
        interpret(g, {})
    with pytest.raises(ExecutionError, match="expected"):
        interpret(g, {"x": good["x"][0]})  # time axis dropped
    with pytest.raises(ExecutionError, match="dtype"):
        interpret(g, {"x": good["x"].double()})
    with pytest.raises(ExecutionError, match="record"):
        interpret(g, good, record=["nope"])


def _torch_block(g: Graph) -> tuple[nn.Module, nn.Module, MultiStepLIF]:
    """The torch modules of conv_bn_lif_graph, loaded with its parameters."""
    p = {k: torch.from_numpy(np.asarray(v)) for k, v in g.params.items()}
    conv1, bn1 = nn.Conv2d(2, 2, 3, padding=1), nn.BatchNorm2d(2)
    conv2 = nn.Conv2d(2, 2, 3, padding=1, bias=False)
    conv1.load_state_dict({"weight": p["conv1.weight"], "bias": p["conv1.bias"]})
    conv2.load_state_dict({"weight": p["conv2.weight"]})
    bn_state = {k: p[f"bn1.{k}"] for k in ("weight", "bias", "running_mean", "running_var")}
    bn1.load_state_dict({**bn_state, "num_batches_tracked": torch.tensor(0)})
    first, second = SeqToANN(conv1, bn1).eval(), SeqToANN(conv2).eval()
    return first, second, MultiStepLIF()


def test_conv_bn_lif_matches_torch_modules_bitwise() -> None:
    g = conv_bn_lif_graph(steps=4)
    x = random_inputs(g, seed=3, scale=3.0)["x"]
    first, second, lif = _torch_block(g)
    with torch.no_grad():
        spikes = lif(first(x))
        rate = (x + second(spikes)).mean(dim=0)
    out = interpret(g, {"x": x}, record=["lif1", "bn1"])
    assert 0 < out["%lif1"].sum() < out["%lif1"].numel()  # a meaningful spike pattern
    assert torch.equal(out["%lif1"], spikes)
    assert torch.equal(out["rate"], rate)
    assert set(interpret(g, {"x": x}, record="lif1")) == {"rate", "%lif1"}


def test_repeat_t_and_mean_t() -> None:
    b = GraphBuilder()
    x = b.input("x", TensorMeta((2, 5), F32, "real"))
    rep = b.add("rep", RepeatT(steps=3), [x])
    s = b.add("lif", LIF(tau=2.0, v_threshold=0.5), [rep])
    b.output("rate", b.add("mean", MeanT(), [s]))
    b.output("rep", rep)
    g = b.build()
    xv = torch.randn(2, 5, generator=torch.Generator().manual_seed(1))
    out = interpret(g, {"x": xv})
    assert torch.equal(out["rep"], xv.expand(3, 2, 5))
    lif = MultiStepLIF(v_threshold=0.5)
    assert torch.equal(out["rate"], lif(xv.expand(3, 2, 5).contiguous()).mean(dim=0))


def test_time_from_axis_and_back() -> None:
    b = GraphBuilder()
    x = b.input("frames", TensorMeta((1, 4, 3, 2), F32, "real"))  # (B, S, C, W)
    seq = b.add("seq", TimeFromAxis(axis=1), [x])
    s = b.add("lif", LIF(), [seq])
    b.output("seq", seq)
    b.output("spikes", s)
    b.output("back", b.add("back", TimeToAxis(axis=1), [s]))
    g = b.build()
    xv = torch.randn(1, 4, 3, 2, generator=torch.Generator().manual_seed(2)) * 2
    out = interpret(g, {"frames": xv})
    assert torch.equal(out["seq"], seq_to_batch(xv))
    expected = MultiStepLIF()(seq_to_batch(xv))
    assert torch.equal(out["spikes"], expected)
    assert torch.equal(out["back"], expected.transpose(0, 1))


def test_lif_v0_and_membrane_equal_stateful_torch_lif() -> None:
    b = GraphBuilder()
    x1 = b.input("x1", TensorMeta((2, 6), F32, "real", steps=3))
    x2 = b.input("x2", TensorMeta((2, 6), F32, "real", steps=2))
    b.output("s1", b.add("lif_a", LIF(), [x1]))
    v = b.add("mem_a", LIFMembrane(), [x1])
    b.output("s2", b.add("lif_b", LIF(), [x2, v]))
    b.output("v2", b.add("mem_b", LIFMembrane(), [x2, v]))
    g = b.build()
    gen = torch.Generator().manual_seed(4)
    a, c = torch.randn(3, 2, 6, generator=gen) * 2, torch.randn(2, 2, 6, generator=gen) * 2
    out = interpret(g, {"x1": a, "x2": c})
    lif = MultiStepLIF()
    assert torch.equal(out["s1"], lif(a))
    assert torch.equal(out["s2"], lif(c))  # the module carries its membrane across calls
    assert lif.v is not None and torch.equal(out["v2"], lif.v)


def _lift_graph(b_n: tuple[int, int, int], d: int, hw: tuple[int, int]) -> Graph:
    bsz, s, n = b_n
    h, w = hw
    c = 3
    b = GraphBuilder()
    feats = b.input("feats", TensorMeta((bsz * s * n, c, h, w), F32, "real"))
    logits = b.input("logits", TensorMeta((bsz * s * n, d, h, w), F32, "real"))
    intr = b.input("intrinsics", TensorMeta((bsz, s, n, 3, 3), F32, "real"))
    extr = b.input("extrinsics", TensorMeta((bsz, s, n, 4, 4), F32, "real"))
    ego = b.input("egomotion", TensorMeta((bsz, s, 6), F32, "real"))
    u, v = torch.meshgrid(torch.linspace(0, 7, w), torch.linspace(0, 7, h), indexing="xy")
    depth = torch.arange(2.0, 2.0 + d).view(-1, 1, 1).expand(d, h, w)
    b.param("frustum", torch.stack((u.expand(d, h, w), v.expand(d, h, w), depth), -1))
    prob = b.add("prob", Softmax(axis=1), [logits])
    lifted = b.add("lift", OuterProduct(axis=1), [feats, prob])
    bound = (-4.0, 4.0, 1.0)
    splat = BEVSplat(frustum="frustum", x_bound=bound, y_bound=bound, n_frames=s, n_cams=n)
    bev = b.add("splat", splat, [lifted, intr, extr, ego])
    fused = b.add("fuse", TemporalFusion(discount=0.5), [bev])
    b.output("states", b.add("ego", EgoPoseChannels(), [fused, ego]))
    return b.build()


def test_lift_splat_matches_model_functions_bitwise() -> None:
    bsz, s, n, d, h, w = 1, 2, 2, 3, 3, 4
    g = _lift_graph((bsz, s, n), d, (h, w))
    gen = torch.Generator().manual_seed(5)
    ins = random_inputs(g, seed=5)
    ins["egomotion"] = torch.randn(bsz, s, 6, generator=gen) * 0.1
    out = interpret(g, ins)
    frustum = torch.as_tensor(g.params["frustum"])
    geometry = frustum_to_ego(
        frustum, ins["intrinsics"].view(bsz * s, n, 3, 3), ins["extrinsics"].view(bsz * s, n, 4, 4)
    )
    lifted = lift_features(ins["feats"], ins["logits"])
    bound = (-4.0, 4.0, 1.0)
    grid = bev_parameters(LiftConfig(x_bound=bound, y_bound=bound))
    bev = splat_sequence(
        lifted.reshape(bsz, s, n, *lifted.shape[1:]),
        geometry.view(bsz, s, *geometry.shape[1:]),
        ins["egomotion"],
        grid,
        0.5,
    )
    expected = torch.cat([bev, egomotion_channels(ins["egomotion"], (8, 8))], dim=-3)
    assert bev.abs().sum() > 0  # points land in the grid
    assert torch.equal(out["states"], expected)


def test_trajectory_cost_and_select_match_cost_function() -> None:
    bsz, m, t, nx = 1, 6, 3, 8
    bound = (-4.0, 4.0, 1.0)
    b = GraphBuilder()
    trajs = b.input("trajs", TensorMeta((bsz, m, t, 2), F32, "real"))
    volume = b.input("volume", TensorMeta((bsz, t, nx, nx), F32, "real"))
    occ = b.input("occupancy", TensorMeta((bsz, t, nx, nx), F32, "spike"))
    hd = b.input("hd", TensorMeta((bsz, 4, nx, nx), F32, "real"))
    target = b.input("target", TensorMeta((bsz, 2), F32, "real"))
    probs = []
    for k, (lo, hi) in enumerate(((0, 2), (2, 4))):
        part = b.add(f"hd{k}", Slice(axis=1, start=lo, stop=hi), [hd])
        soft = b.add(f"soft{k}", Softmax(axis=1), [part])
        probs.append(b.add(f"p{k}", Select(axis=1, index=1), [soft]))
    op = TrajectoryCost(x_bound=bound, y_bound=bound)
    cost = b.add("cost", op, [trajs, volume, occ, probs[0], probs[1], target])
    b.output("cost", cost)
    b.output("best", b.add("select", TrajectorySelect(), [trajs, cost]))
    g = b.build()
    gen = torch.Generator().manual_seed(6)
    ins = {
        "trajs": torch.randn(bsz, m, t, 2, generator=gen) * 2,
        "volume": torch.rand(bsz, t, nx, nx, generator=gen) * 10,
        "occupancy": (torch.rand(bsz, t, nx, nx, generator=gen) > 0.7).float(),
        "hd": torch.randn(bsz, 4, nx, nx, generator=gen),
        "target": torch.randn(bsz, 2, generator=gen),
    }
    out = interpret(g, ins)
    fn = sad_cost.CostFunction(
        bev_grid.BevGrid(bound, bound), bev_grid.EgoBox(), sad_cost.CostWeights()
    )
    hd_map = ins["hd"]
    fc, fo = fn(
        ins["volume"], ins["trajs"], ins["occupancy"], hd_map[:, :2], hd_map[:, 2:], ins["target"]
    )
    total = fc + fo.sum(dim=-1)
    assert torch.equal(out["cost"], total)
    assert torch.equal(out["best"], ins["trajs"][0, int(total[0].argmin())].unsqueeze(0))


def test_compare_outputs_counts_flips_and_errors() -> None:
    g = conv_bn_lif_graph(steps=4)
    ins = random_inputs(g, seed=3, scale=3.0)
    a = interpret(g, ins, record=["lif1", "bn1"])
    b = {k: v.clone() for k, v in a.items()}
    b["%lif1"].view(-1)[0] = 1.0 - b["%lif1"].view(-1)[0]
    b["rate"] = b["rate"] * (1 + 1e-3)
    report = compare_outputs(a, b, g)
    assert not report.identical
    assert report["%lif1"].flips == 1 and report.total_flips == 1
    assert report["%lif1"].flip_fraction == pytest.approx(1 / a["%lif1"].numel())
    assert report["%bn1"].bitwise and report["%bn1"].kind == "real"
    assert report["rate"].max_rel_error == pytest.approx(1e-3, rel=1e-2)
    assert "flips 1/" in report.format()
    assert compare_outputs(a, a, g).identical


def test_batchnorm_kernel_uses_running_stats() -> None:
    b = GraphBuilder()
    x = b.input("x", TensorMeta((3, 2, 4), F32, "real", steps=2))
    for name, val in (("m", [0.5, -1.0]), ("v", [2.0, 0.25]), ("w", [1.5, 0.5]), ("b", [0.1, 0.2])):
        b.param(name, np.asarray(val, np.float32))
    bn = BatchNorm(running_mean="m", running_var="v", weight="w", bias="b", eps=1e-3)
    b.output("y", b.add("bn", bn, [x]))
    g = b.build()
    xv = torch.randn(2, 3, 2, 4, generator=torch.Generator().manual_seed(7))
    module = nn.BatchNorm1d(2, eps=1e-3).eval()
    module.load_state_dict(
        {
            "running_mean": torch.tensor([0.5, -1.0]),
            "running_var": torch.tensor([2.0, 0.25]),
            "weight": torch.tensor([1.5, 0.5]),
            "bias": torch.tensor([0.1, 0.2]),
            "num_batches_tracked": torch.tensor(0),
        }
    )
    with torch.no_grad():
        assert torch.equal(interpret(g, {"x": xv})["y"], SeqToANN(module)(xv))
