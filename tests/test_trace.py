"""The torch.fx tracer: SAD as one IR graph (kinds, time ops, golden dumps, differential)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
import torch
from torch import nn

from sad_deploy.errors import TraceError, UnsupportedOpError
from sad_deploy.interpret import interpret
from sad_deploy.ir import (
    LIF,
    ConcatT,
    Conv2d,
    Graph,
    LIFMembrane,
    Linear,
    MeanT,
    RepeatT,
    SynapseOp,
    TimeFromAxis,
    format_graph,
    verify,
)
from sad_deploy.sad import SAD, SADConfig, build_model
from sad_deploy.tracing import example_inputs, planning_candidates, trace, trace_module
from sad_deploy.tracing.stages import SADTraceRoot
from tests.official_ref import reference_config
from tests.test_sad_model import _inputs

GOLDEN = Path(__file__).parent / "golden"
FORWARD_KEYS = ("depth_prediction", "cam_front", "segmentation", "pedestrian", "hdmap")


def golden_graphs() -> dict[str, Graph]:
    """The graphs dumped to tests/golden (regenerate with scripts/regen_golden.py)."""
    torch.manual_seed(0)
    graphs = {}
    for name, cfg in (("tiny", SADConfig.load("tiny")), ("official_ref", reference_config())):
        graphs[f"trace_{name}"] = trace(build_model(cfg), example_inputs(cfg))
    return graphs


@pytest.fixture(scope="module")
def tiny() -> SAD:
    torch.manual_seed(0)
    model = build_model("tiny")
    model.encoder_chunk = None  # the graph encodes all images as one batch, like the official
    for m in model.modules():  # spread BN so the spiking layers fire (fresh BN is silent)
        if isinstance(m, nn.BatchNorm2d) and m.running_var is not None:
            m.running_var.fill_(0.05)
    return model


@pytest.fixture(scope="module")
def official_graph() -> Graph:
    torch.manual_seed(0)
    cfg = reference_config()
    return trace(build_model(cfg), example_inputs(cfg))


Scene = dict[str, Any]
"""Model inputs as evaluate.py has them (tensors with a batch axis, the command string)."""


def scene(model: SAD, command: str = "LEFT", seed: int = 0) -> Scene:
    cfg = model.cfg
    image, intrinsics, extrinsics, ego = _inputs(cfg, 1, seed)
    g = torch.Generator().manual_seed(seed)
    sample = torch.randn(1, cfg.planning.sample_num, cfg.n_future_frames + 1, 3, generator=g)
    return {
        "image": image,
        "intrinsics": intrinsics,
        "extrinsics": extrinsics,
        "future_egomotion": ego,
        "sample_trajectory": sample.cumsum(2),
        "command": command,
        "target_point": torch.zeros(1, 2),
    }


def graph_inputs(model: SAD, s: Scene) -> dict[str, torch.Tensor]:
    trajs = planning_candidates(s["sample_trajectory"], [s["command"]], model.cfg)
    keys = ("image", "intrinsics", "extrinsics", "future_egomotion", "target_point")
    return {**{k: s[k] for k in keys}, "trajs": trajs}


@torch.no_grad()
def torch_reference(model: SAD, s: Scene) -> dict[str, torch.Tensor]:
    """SAD.forward then Planning.plan, as the official evaluate.py calls them."""
    out = model(s["image"], s["intrinsics"], s["extrinsics"], s["future_egomotion"])
    n = model.cfg.time_receptive_field
    occupancy = out["segmentation"].argmax(2) | out["pedestrian"].argmax(2)
    plan = model.planning.plan(
        out["cam_front"],
        s["sample_trajectory"][:, :, 1:],
        out["costvolume"][:, n:],
        occupancy[:, n:].bool(),
        out["hdmap"],
        [s["command"]],
        s["target_point"],
        egomotion=s["future_egomotion"][:, :n],
    )
    ref = {k: v for k, v in out.items() if v is not None}
    ref.update(final_traj=plan.final_traj, selected_traj=plan.selected_traj)
    return ref


def assert_matches(got: dict[str, torch.Tensor], ref: dict[str, torch.Tensor]) -> None:
    """Spike-driven outputs equal within 1e-4 relative; the plan within 1e-4 m."""
    for key in (*FORWARD_KEYS, "costvolume"):
        scale = ref[key].abs().max().clamp(min=1e-6)
        assert ((got[key] - ref[key]).abs().max() / scale).item() <= 1e-4, key
    assert (got["final_traj"] - ref["final_traj"]).abs().max().item() <= 1e-4
    assert torch.equal(got["selected_traj"], ref["selected_traj"])


# -- the graph ------------------------------------------------------------------------------


def test_tiny_graph_inputs_outputs_and_shapes(tiny: SAD) -> None:
    cfg = tiny.cfg
    graph = trace(tiny, example_inputs(cfg))
    verify(graph)
    assert [i.name for i in graph.inputs] == [
        "image", "intrinsics", "extrinsics", "future_egomotion", "trajs", "target_point",
    ]  # fmt: skip
    x, y, _ = cfg.bev_dimension
    h8, w8 = cfg.feature_size
    want = {
        "depth_prediction": (1, 3, 6, cfg.depth_bins, h8, w8),
        "cam_front": (1, cfg.encoder.out_channels, h8, w8),
        "segmentation": (1, 9, 2, x, y),
        "pedestrian": (1, 9, 2, x, y),
        "hdmap": (1, 4, x, y),
        "costvolume": (1, 9, x, y),
        "plan_cost": (1, 600),
        "selected_index": (1,),
        "selected_traj": (1, 6, 3),
        "final_traj": (1, 6, 3),
    }
    got = {k: graph.meta(v) for k, v in graph.outputs.items()}
    assert {k: m.shape for k, m in got.items()} == want
    assert all(m.steps == 1 for m in got.values())
    # Parameters are the model's own tensors, named by their state_dict keys.
    sd = tiny.state_dict()
    w = "encoder.patch_embed.downsample1_1.encode_conv.weight"
    param = graph.params[w]
    assert isinstance(param, torch.Tensor) and param.data_ptr() == sd[w].data_ptr()
    assert set(graph.params) - set(sd) <= {
        n.name for n in graph.nodes if n.op.type_name == "Constant"
    }


def test_perception_only_graph_has_the_forward_keys(tiny: SAD) -> None:
    inputs = example_inputs(tiny.cfg, planning=False)
    graph = trace(tiny, inputs)
    assert list(graph.outputs) == [*FORWARD_KEYS, "costvolume"]


def test_time_ops_and_neuron_state(official_graph: Graph) -> None:
    g = official_graph
    by_type: dict[str, list[str]] = {}
    for n in g.nodes:
        by_type.setdefault(n.op.type_name, []).append(n.name)
    repeat = [g.node(n) for n in by_type["RepeatT"]]
    assert [(r.op, r.inputs) for r in repeat] == [
        (RepeatT(steps=4), ("encoder.patch_embed.downsample1_1.encode_bn",))
    ]
    assert isinstance(g.node("encoder.mean").op, MeanT)
    assert len(by_type["MeanT"]) == 3  # head_lif rate map and both DeepLab heads
    # The 3 present/past frames become time steps and join the 6 predicted spike frames.
    trunk_in = g.node(g.node("future_prediction.layer1.0.conv1").inputs[0])
    assert isinstance(trunk_in.op, ConcatT) and trunk_in.meta.steps == 9
    assert isinstance(g.node(trunk_in.inputs[0]).op, TimeFromAxis)
    assert [g.meta(i).kind for i in trunk_in.inputs] == ["real", "spike"]
    lifs = [n for n in g.nodes if isinstance(n.op, LIF)]
    calls = {p: sum(1 for n in lifs if re.fullmatch(rf"{p}(:\d+)?", n.name)) for p in (
        "future_prediction.dual_lif.lif1",
        "future_prediction.dual_lif.lif2",
        "future_prediction.dual_lif.conv_decoder_lif.2",
        "decoder.up1_lif",
    )}  # fmt: skip
    assert list(calls.values()) == [6, 8, 6, 2]
    # up1_lif's second call starts from the membrane its first call left.
    second = g.node("decoder.up1_lif:1")
    v0 = g.node(second.inputs[1])
    assert isinstance(v0.op, LIFMembrane) and v0.inputs == g.node("decoder.up1_lif").inputs
    # The mixer's membranes are overwritten by softmax(present BEV, dim=2).
    for name in ("future_prediction.dual_lif.lif1", "future_prediction.dual_lif.lif2:2"):
        assert g.node(g.node(name).inputs[1]).op.type_name == "Softmax"
    # Encoder 17 + 14 (ASPP), decoder 14 + 3 + 2 (up1_lif), SEW 12, mixer 6 + 8 + 6 calls.
    assert sum(isinstance(n.op, LIF) for n in g.nodes) == 82


# Which synapses see spikes (ACs) and which real values (MACs): sad_architecture.md section 4.
# The ASPP projection conv reads the pooling branch's bilinear upsampling, which is real; the
# 11.8 / 8.8 G real-input MACs of the heads in section 7.3 include it.
_BOTTLENECKS = r"(present_distribution\.encoder\.model|planning\.reduce_channel)\.\d"
_KIND_RULES: tuple[tuple[str, str], ...] = (
    (r"encoder\.patch_embed\.downsample1_1\.encode_conv", "real"),
    (r"encoder\.patch_embed\.downsample(1_2|2|3)\.encode_conv", "spike"),
    (r"encoder\.patch_embed\.ConvBlock\d_\d\.0\.conv\d\.0\.0", "spike"),
    (r"encoder\.(feature|depth)_layer_1\.0\.convs\.[0-3]\.0\.0", "spike"),
    (r"encoder\.(feature|depth)_layer_1\.0\.convs\.4\.1\.0", "real"),
    (r"encoder\.(feature|depth)_layer_1\.0\.project\.0\.0", "real"),
    (r"encoder\.(feature|depth)_layer_1\.(1|4)\.0", "spike"),
    (r"encoder\.(feature|depth)_layer_2\.conv\.[02]", "real"),
    (rf"{_BOTTLENECKS}\.layers\.conv_down_project", "real"),
    (rf"{_BOTTLENECKS}\.projection\.conv_skip_proj", "real"),
    (rf"{_BOTTLENECKS}\.layers\.conv(_up_project)?", "spike"),
    (r"present_distribution\.decoder\.1", "real"),
    (r"future_prediction\.dual_lif\.conv_update_1\.0(:\d)?", "real"),
    (r"future_prediction\.dual_lif\.conv_update_2\.0(:[12])?", "real"),
    (r"future_prediction\.dual_lif\.conv_update_2\.0:[3-7]", "spike"),
    (r"future_prediction\.dual_lif\.conv_decoder_lif\.0(:\d)?", "spike"),
    (r"future_prediction\.layer\d\.\d\.conv1", "real"),
    (r"future_prediction\.layer\d\.\d\.conv2", "spike"),
    (r"decoder\.first_conv\.0", "spike"),
    (r"decoder\.layer\d\.\d\.(conv\d|downsample\.0)", "spike"),
    (r"decoder\.up\d_skip\.upsample_layer\.2\.0", "spike"),
    (r"decoder\.(segmentation|pedestrian|hdmap|costvolume)_head\.0", "spike"),
    (r"decoder\.(segmentation|pedestrian|costvolume)_head\.2|decoder\.hdmap_head\.1", "real"),
    (r"planning\.GRU\.linear_(ih|hh)(:\d)?", "real"),
    (r"planning\.decoder\.[01](:\d)?", "real"),
)


def test_synapse_input_kinds_match_the_architecture(official_graph: Graph) -> None:
    g = official_graph
    synapses = [n for n in g.nodes if isinstance(n.op, SynapseOp)]
    assert {type(n.op) for n in synapses} == {Conv2d, Linear}
    wrong, unmatched = [], []
    for n in synapses:
        rules = [kind for pattern, kind in _KIND_RULES if re.fullmatch(pattern, n.name)]
        if len(rules) != 1:
            unmatched.append((n.name, rules))
        elif g.meta(n.inputs[0]).kind != rules[0]:
            wrong.append((n.name, g.meta(n.inputs[0]).kind, rules[0]))
    assert not unmatched and not wrong
    unused = [p for p, _ in _KIND_RULES if not any(re.fullmatch(p, n.name) for n in synapses)]
    assert not unused


def test_golden_dumps() -> None:
    for name, graph in golden_graphs().items():
        path = GOLDEN / f"{name}.txt"
        assert path.is_file(), f"{path} missing; run scripts/regen_golden.py"
        assert format_graph(graph) == path.read_text(), f"{name}: rerun scripts/regen_golden.py"


# -- differential: the IR interpreter against the torch model ----------------------------------


def test_interpreter_matches_torch_on_tiny(tiny: SAD) -> None:
    s = scene(tiny)
    inputs = graph_inputs(tiny, s)
    graph = trace(tiny, inputs)
    ref = torch_reference(tiny, s)
    got = interpret(graph, inputs)
    for key in (*FORWARD_KEYS, "costvolume", "final_traj", "selected_traj"):
        assert torch.equal(got[key], ref[key]), key  # this CPU build is bitwise equal
    assert_matches(got, ref)
    assert got["plan_cost"].shape == (1, tiny.cfg.planning.sample_num // 3)


@pytest.mark.slow
def test_trace_root_run_eagerly_is_the_model(tiny: SAD) -> None:
    s = scene(tiny, "FORWARD", seed=1)
    with torch.no_grad():
        eager = SADTraceRoot(tiny)(**graph_inputs(tiny, s))
    ref = torch_reference(tiny, s)
    for key in ref:
        assert torch.equal(eager[key], ref[key]), key


@pytest.mark.slow
def test_interpreter_matches_torch_with_batch_two(tiny: SAD) -> None:
    scenes = [scene(tiny, c, seed=i) for i, c in enumerate(("LEFT", "RIGHT"))]
    inputs = [graph_inputs(tiny, s) for s in scenes]
    batch = {k: torch.cat([i[k] for i in inputs]) for k in inputs[0]}
    got = interpret(trace(tiny, batch), batch)
    for i, s in enumerate(scenes):
        assert_matches({k: v[i : i + 1] for k, v in got.items()}, torch_reference(tiny, s))


@pytest.mark.slow
def test_interpreter_matches_torch_on_synthetic_scenes(tiny: SAD) -> None:
    from sad_deploy.data.synthetic import SceneConfig, SyntheticDataset

    data = SyntheticDataset(SceneConfig.for_model(tiny.cfg), 2, seed=3)
    for i in range(len(data)):
        sample = data[i]
        s: Scene = {k: v[None] if isinstance(v, torch.Tensor) else v for k, v in sample.items()}
        inputs = graph_inputs(tiny, s)
        assert_matches(interpret(trace(tiny, inputs), inputs), torch_reference(tiny, s))


# -- errors and helpers -------------------------------------------------------------------------


class _Gelu(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.body = nn.Sequential(nn.Conv2d(3, 4, 3), nn.GELU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x)


class _Sin(nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sin(x)


def test_unsupported_module_and_function_name_path_source_and_supported() -> None:
    x = {"x": torch.zeros(1, 3, 8, 8)}
    with pytest.raises(UnsupportedOpError) as err:
        trace_module(_Gelu(), x)
    msg = str(err.value)
    assert "torch.nn.modules.activation.GELU" in msg and "body.1" in msg
    assert "test_trace.py:" in msg and "supported: modules:" in msg and "Conv2d" in msg
    with pytest.raises(UnsupportedOpError, match=r"function sin at <root> \(tests/test_trace"):
        trace_module(_Sin(), x)


def test_trace_refuses_training_mode_and_wrong_inputs(tiny: SAD) -> None:
    inputs = example_inputs(tiny.cfg)
    with pytest.raises(TraceError, match="missing"):
        trace(tiny, {k: v for k, v in inputs.items() if k != "image"})
    tiny.train()
    try:
        with pytest.raises(TraceError, match="eval"):
            trace(tiny, inputs)
    finally:
        tiny.eval()
    trace(tiny, inputs)
    assert all(getattr(m, "v", None) is None for m in tiny.modules())  # states left clean


def test_planning_candidates_is_the_model_command_block(tiny: SAD) -> None:
    s = scene(tiny, "RIGHT")
    trajs = planning_candidates(s["sample_trajectory"], ["RIGHT"], tiny.cfg)
    assert torch.equal(trajs[0], s["sample_trajectory"][0, 1200:, 1:])
    with pytest.raises(Exception, match="not among"):
        planning_candidates(s["sample_trajectory"], ["UP"], tiny.cfg)


@pytest.mark.slow
def test_interpreter_matches_the_official_reference_bundle(shared_dir: Path) -> None:
    """interpret(trace(SAD)) with the bundle's weights against the official implementation."""
    from sad_deploy.sad import load_checkpoint
    from tests.official_ref import Bundle, official_weights

    model = SAD(reference_config()).eval()
    load_checkpoint(model, official_weights(shared_dir), strict=False)
    bundle = Bundle(shared_dir)
    command = str(bundle.ref["in_command"][0])
    s: Scene = {
        "image": bundle.t("in_image_f16").float(),
        **{k: bundle.t(f"in_{k}") for k in ("intrinsics", "extrinsics", "future_egomotion")},
        "sample_trajectory": bundle.t("in_sample_trajectory"),
        "command": command,
        "target_point": bundle.t("in_target_point"),
    }
    inputs = graph_inputs(model, s)
    got = interpret(trace(model, inputs), inputs)
    ref = {k: bundle.t(f"out_{k}") for k in (*FORWARD_KEYS, "costvolume")}
    ref.update(final_traj=bundle.t("plan_final_traj"), selected_traj=bundle.t("plan_selected_traj"))
    assert_matches(got, ref)
    block = model.cfg.planning.sample_num // 3
    start = model.cfg.planning.commands.index(command) * block
    assert int(got["selected_index"][0]) + start == int(bundle.t("plan_selected_index")[0])
