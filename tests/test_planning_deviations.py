"""The opt-in planning deviations: residual SGRU refinement and the ego-motion prior.

Off (the official default) they change nothing; on, the torch head, the IR kernel, the traced
graph's interpreter and the ONNX lowering agree, and the prior is checked on a hand-computed case.
"""

from __future__ import annotations

import math

import numpy as np
import onnxruntime as ort
import pytest
import torch
from torch import nn

from sad_deploy.errors import DataError, GraphError
from sad_deploy.export import to_onnx
from sad_deploy.interpret import interpret
from sad_deploy.ir import EgoMotionPrior, GraphBuilder, TensorMeta
from sad_deploy.sad import SAD, SADConfig, build_model
from sad_deploy.sad.motion_prior import EgoPrior, extrapolate, prior_cost
from sad_deploy.sad.planning import Planning
from sad_deploy.tracing import trace
from tests.test_sad_model import _inputs, _plan_inputs
from tests.test_trace import assert_matches, graph_inputs, scene, torch_reference

# One past step of the ego: 2 m straight ahead while turning left by 90 degrees. Its pose vector
# is that of inverse(step) = [Rz(-pi/2), -Rz(-pi/2) (2, 0)] = translation (0, 2), yaw -pi/2.
STEP_VEC = (0.0, 2.0, 0.0, 0.0, 0.0, -math.pi / 2)
# The step repeated (x lateral right, y forward): (2, 0) -> (2, 2) -> (0, 2) in (fwd, left).
CTRV_POINTS = ((0.0, 2.0), (-2.0, 2.0), (-2.0, 0.0))
CV_POINTS = ((0.0, 2.0), (0.0, 4.0), (0.0, 6.0))


def _egomotion() -> torch.Tensor:
    """(1, 3, 6) past ego motion: row 1 is the last past step; rows 0 and 2 must not be read."""
    ego = torch.full((1, 3, 6), 7.0)
    ego[0, 1] = torch.tensor(STEP_VEC)
    return ego


def _candidates() -> torch.Tensor:
    """(1, 3, 3, 2): the CTRV points, the CV points, the CTRV points moved by (3, 4)."""
    ctrv, cv = torch.tensor(CTRV_POINTS), torch.tensor(CV_POINTS)
    return torch.stack([ctrv, cv, ctrv + torch.tensor([3.0, 4.0])])[None]


def _tiny(**planning: object) -> SAD:
    cfg = SADConfig.load("tiny")
    cfg = cfg.model_copy(update={"planning": cfg.planning.model_copy(update=planning)})
    torch.manual_seed(0)
    model = SAD(cfg).eval()
    model.encoder_chunk = None
    for m in model.modules():  # spread BN so the spiking layers fire (fresh BN is silent)
        if isinstance(m, nn.BatchNorm2d) and m.running_var is not None:
            m.running_var.fill_(0.05)
    return model


# -- the prior, by hand ---------------------------------------------------------------------


@pytest.mark.parametrize(("mode", "points"), [("ctrv", CTRV_POINTS), ("cv", CV_POINTS)])
def test_extrapolation_of_the_last_past_step(mode: str, points: tuple) -> None:
    got = extrapolate(_egomotion(), 3, mode)  # type: ignore[arg-type]
    torch.testing.assert_close(got[0], torch.tensor(points), atol=1e-6, rtol=0)


def test_prior_cost_is_the_weighted_sum_of_point_distances() -> None:
    cost = prior_cost(_candidates(), _egomotion(), 2.0, "ctrv")
    # CTRV: 0; CV: 0 + |(2, 2)| + |(2, 6)|; moved: three 5 m misses; all x 2.
    want = torch.tensor([[0.0, 2 * (math.sqrt(8) + math.sqrt(40)), 30.0]])
    torch.testing.assert_close(cost, want, atol=1e-5, rtol=0)


def _prior_graph(mode: str) -> tuple[GraphBuilder, dict[str, torch.Tensor]]:
    b = GraphBuilder()
    b.input("trajs", TensorMeta((1, 3, 3, 2), "float32", "real"))
    b.input("ego", TensorMeta((1, 3, 6), "float32", "real"))
    b.output("prior", b.add("prior", EgoMotionPrior(weight=2.0, mode=mode), ["trajs", "ego"]))
    return b, {"trajs": _candidates(), "ego": _egomotion()}


@pytest.mark.parametrize("mode", ["ctrv", "cv"])
def test_kernel_and_onnx_lowering_match_the_model_function(mode: str) -> None:
    builder, inputs = _prior_graph(mode)
    graph = builder.build()
    want = prior_cost(inputs["trajs"], inputs["ego"], 2.0, mode)  # type: ignore[arg-type]
    assert torch.equal(interpret(graph, inputs)["prior"], want)
    model, report = to_onnx(graph)
    assert report.cut == []
    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    (got,) = sess.run(["prior"], {k: v.numpy()[None] for k, v in inputs.items()})
    np.testing.assert_allclose(got[0], want.numpy(), rtol=1e-6, atol=1e-5)


def test_inference_refuses_an_unknown_mode_and_a_single_frame() -> None:
    with pytest.raises(GraphError, match=r"mode='linear' is unknown; use one of \['cv'"):
        _prior_graph("linear")
    b = GraphBuilder()
    b.input("trajs", TensorMeta((1, 3, 3, 2), "float32", "real"))
    b.input("ego", TensorMeta((1, 1, 6), "float32", "real"))
    with pytest.raises(GraphError, match="1 frame"):
        b.add("prior", EgoMotionPrior(), ["trajs", "ego"])


# -- the head -------------------------------------------------------------------------------


def test_defaults_are_the_official_head() -> None:
    for cfg in (SADConfig().planning, SADConfig.load("official").planning):
        assert not cfg.residual_refine and cfg.ego_prior_weight == 0.0
    official = build_model("official").planning
    assert not official.residual and official.ego_prior is None
    # The deviations add no parameter: the tiny state_dict keys are those of the official head.
    on, off = _tiny(), _tiny(residual_refine=False, ego_prior_weight=0.0)
    assert on.state_dict().keys() == off.state_dict().keys()


def _official_rollout(head: Planning, selected: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """x_0 = 0, h_{i+1} = SGRU([x_i; tau[i]; 0], h_i), x_{i+1} = decoder(h_{i+1})."""
    x, points = torch.zeros(1, 2), []
    for i in range(selected.shape[1]):
        h = head.GRU(torch.cat([x, selected[:, i, :2], torch.zeros(1, 2)], dim=-1), h)
        x = head.decoder(h)
        points.append(x)
    return torch.stack(points, dim=1)


@torch.no_grad()
def test_off_the_plan_ignores_the_ego_motion_and_is_the_official_rollout() -> None:
    model = _tiny(residual_refine=False, ego_prior_weight=0.0)
    cfg = model.cfg
    out = model(*_inputs(cfg, 1))
    args = _plan_inputs(cfg, out, 1)
    with_ego = model.planning.plan(*args[:2], *args[3:])
    without = model.planning.plan(*args[:2], *args[3:8])
    assert with_ego.cost_prior is None
    for key in ("cost_fc", "cost_fo", "selected_index", "final_traj"):
        assert torch.equal(getattr(with_ego, key), getattr(without, key)), key
    total = with_ego.cost_fc + with_ego.cost_fo.sum(-1)
    assert int(with_ego.selected_index) == int(total.argmin()) % model.planning.num  # LEFT
    rollout = _official_rollout(model.planning, with_ego.selected_traj, with_ego.h0)
    assert torch.equal(with_ego.final_traj[..., :2], rollout)


@torch.no_grad()
def test_a_zeroed_residual_head_returns_the_selected_candidate() -> None:
    model = _tiny(residual_refine=True)
    cfg = model.cfg
    out = model(*_inputs(cfg, 1))
    plan = model.planning.plan(*(lambda a: (*a[:2], *a[3:]))(_plan_inputs(cfg, out, 1)))
    assert torch.equal(plan.final_traj[..., :2], plan.selected_traj[..., :2])
    assert torch.equal(plan.final_traj[..., 2], torch.zeros_like(plan.final_traj[..., 2]))


@torch.no_grad()
def test_the_prior_moves_the_selection_and_needs_the_ego_motion() -> None:
    model = _tiny(ego_prior_weight=1e4)
    cfg = model.cfg
    out = model(*_inputs(cfg, 1))
    args = _plan_inputs(cfg, out, 1)
    with pytest.raises(DataError, match="egomotion"):
        model.planning.plan(*args[:2], *args[3:8])
    plan = model.planning.plan(*args[:2], *args[3:])
    assert plan.cost_prior is not None and plan.cost_prior.shape == plan.cost_fc.shape
    # At this weight the prior decides: the pick is the commanded candidate nearest p_t.
    prior = EgoPrior(1.0, "ctrv")(args[1][:, :600, :, :2], args[8])
    assert int(plan.selected_index) == int(prior.argmin())


# -- through the tracer ---------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["ctrv", "cv"])
def test_traced_graph_matches_torch_with_both_deviations(mode: str) -> None:
    model = _tiny(residual_refine=True, ego_prior_weight=100.0, ego_prior=mode)
    last = model.planning.decoder[-1]
    assert isinstance(last, nn.Linear)
    with torch.no_grad():  # a trained-looking correction, so the residual add is exercised
        last.weight.normal_(0.0, 0.5, generator=torch.Generator().manual_seed(1))
        last.bias.fill_(0.3)
    s = scene(model, "FORWARD", seed=2)
    inputs = graph_inputs(model, s)
    graph = trace(model, inputs)
    assert sum(isinstance(n.op, EgoMotionPrior) for n in graph) == 1
    ref = torch_reference(model, s)
    assert not torch.equal(ref["final_traj"][..., :2], ref["selected_traj"][..., :2])
    assert_matches(interpret(graph, inputs), ref)
