"""SAD planning (cost, selection, spiking GRU) against the official reference bundle."""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from sad_deploy.errors import CheckpointError, DataError
from sad_deploy.sad.bev_grid import BevGrid, polygon_cells
from sad_deploy.sad.cost import CostWeights, LaneDividerCost, binary_map
from sad_deploy.sad.neurons import Heaviside
from sad_deploy.sad.planning import Planning, PlanResult

BOUND = (-24.0, 24.0, 0.5)
COMMANDS = ("LEFT", "FORWARD", "RIGHT")
N_PRESENT = 3


@pytest.fixture(scope="module")
def ref_dir(shared_dir: Path) -> Path:
    """shared/reference (``shared_dir`` comes from tests/conftest.py)."""
    return shared_dir / "reference"


@pytest.fixture(scope="module")
def bundle(ref_dir: Path) -> Path:
    return ref_dir / "official_ref_visible"


def make_planning(bound: tuple[float, float, float] = BOUND) -> Planning:
    return Planning(64, 6, 256, bound, bound, CostWeights(), 4.084, 1.85, 1800, COMMANDS)


@pytest.fixture(scope="module")
def weights(ref_dir: Path) -> dict[str, torch.Tensor]:
    sys.path.insert(0, str(ref_dir))
    import sadweights

    sd: dict[str, torch.Tensor] = sadweights.make_state_dict(
        str(ref_dir / "sad_official_state_dict.json"), seed=1
    )
    return {k[len("planning.") :]: v for k, v in sd.items() if k.startswith("planning.")}


@pytest.fixture(scope="module")
def ref(bundle: Path) -> dict[str, Any]:
    z = np.load(bundle / "ref.npz")
    wanted = [k for k in z.files if k.startswith(("out_", "plan", "in_s", "in_gt", "in_t"))]
    out: dict[str, Any] = {
        k: z[k] if z[k].dtype.kind == "U" else torch.from_numpy(z[k]) for k in wanted
    }
    out["in_command"] = z["in_command"]
    return out


def loaded(weights: dict[str, torch.Tensor], train: bool = False) -> Planning:
    plan = make_planning()
    own = plan.state_dict()
    own.update(weights)
    plan.load_state_dict(own, strict=True)
    return plan.train(train)


def main_args(ref: dict[str, Any]) -> tuple[Any, ...]:
    """The README's argument table for the main case (without gt_trajs)."""
    seg, ped = ref["out_segmentation"], ref["out_pedestrian"]
    occupied = torch.logical_or(seg.argmax(2, keepdim=True), ped.argmax(2, keepdim=True))
    return (
        ref["out_cam_front"],
        ref["in_sample_trajectory"][:, :, 1:],
        ref["out_costvolume"][:, N_PRESENT:],
        occupied[:, N_PRESENT:].squeeze(2),
        ref["out_hdmap"],
        list(ref["in_command"]),
        ref["in_target_point"],
    )


def plan2_args(ref: dict[str, Any]) -> tuple[Any, ...]:
    return (
        ref["out_cam_front"],
        ref["in_sample_trajectory"][:, :, 1:],
        ref["plan2_in_cost_volume"],
        ref["plan2_in_semantic_pred"],
        ref["plan2_in_hd_map"],
        list(ref["plan2_in_command"]),
        ref["plan2_in_target_point"],
    )


def max_abs(a: torch.Tensor, b: torch.Tensor) -> float:
    return (a - b).abs().max().item()


def assert_official(res: PlanResult, ref: dict[str, Any], tag: str) -> None:
    """README tier-B planning tolerances (this CPU build measures 0.0 on every array)."""
    assert res.selected_index.tolist() == ref[f"{tag}_selected_index"].tolist()
    for name in ("cost_fc", "cost_fo"):
        mine, theirs = getattr(res, name), ref[f"{tag}_{name}"]
        assert torch.all((mine - theirs).abs() <= 1e-3 + 1e-5 * theirs.abs()), name
    assert max_abs(res.final_traj, ref[f"{tag}_final_traj"]) <= 1e-4
    assert torch.equal(res.selected_traj, ref[f"{tag}_selected_traj"])


def test_state_dict_keys_and_shapes_match_official(ref_dir: Path) -> None:
    entries = json.loads((ref_dir / "sad_official_state_dict.json").read_text())
    official = {
        e["key"][len("planning.") :]: tuple(e["shape"])
        for e in entries
        if e["key"].startswith("planning.")
    }
    mine = {k: tuple(v.shape) for k, v in make_planning().state_dict().items()}
    assert mine == official


def test_geometry_buffers_follow_the_bounds() -> None:
    sd = make_planning().state_dict()
    terms = ("safetycost", "headwaycost", "lrdividercost", "comfortcost", "progresscost")
    for term in (*terms, "rulecost", "costvolume"):
        assert sd[f"cost_function.{term}.dx"].tolist() == [0.5, 0.5]
        assert sd[f"cost_function.{term}.bx"].tolist() == [-23.75, -23.75]
    assert sd["cost_function.safetycost.w"].tolist() == [1.0, 1.0]


def test_loading_buffers_of_another_grid_is_refused() -> None:
    plan = make_planning()
    sd = plan.state_dict()
    sd["cost_function.rulecost.bx"] = torch.tensor([-49.75, -49.75])  # a 200 x 200 checkpoint
    with pytest.raises(CheckpointError, match="X_BOUND"):
        plan.load_state_dict(sd)


def test_main_case_matches_official(weights: dict[str, torch.Tensor], ref: dict[str, Any]) -> None:
    with torch.no_grad():
        res = loaded(weights).plan(*main_args(ref))
    assert_official(res, ref, "plan")
    assert max_abs(res.h0, ref["plan_h0"]) <= 1e-5
    total = (res.cost_fc + res.cost_fo.sum(-1))[0]
    assert total.min().item() == pytest.approx(793.4562, abs=1e-3)


def test_plan2_matches_official(weights: dict[str, torch.Tensor], ref: dict[str, Any]) -> None:
    with torch.no_grad():
        res = loaded(weights).plan(*plan2_args(ref))
    assert_official(res, ref, "plan2")
    assert 0 <= res.selected_index.item() < 600  # LEFT third


def test_spike_hashes_match_official(
    weights: dict[str, torch.Tensor], ref: dict[str, Any], bundle: Path
) -> None:
    plan = loaded(weights)
    seen: dict[str, list[torch.Tensor]] = {}
    for name, mod in plan.named_modules():
        if isinstance(mod, Heaviside):
            mod.register_forward_hook(
                lambda _m, _i, out, name=name: seen.setdefault(name, []).append(out.detach())
            )
    with torch.no_grad():
        plan.plan(*main_args(ref))
    stats = json.loads((bundle / "stats.json").read_text())["spike_sha256_per_call"]
    assert len(seen) == 14
    for name, outs in seen.items():
        assert all(torch.all((o == 0) | (o == 1)) for o in outs), name
        packed = [np.packbits((o.numpy() != 0).ravel()).tobytes() for o in outs]
        assert [hashlib.sha256(p).hexdigest() for p in packed] == stats[f"planning.{name}"], name


def test_forward_eval_returns_zero_loss_and_final_traj(
    weights: dict[str, torch.Tensor], ref: dict[str, Any]
) -> None:
    cam, trajs, volume, occupied, hd_map, commands, target = main_args(ref)
    with torch.no_grad():
        loss, final = loaded(weights)(
            cam, trajs, ref["in_gt_trajectory"][:, 1:], volume, occupied, hd_map, commands, target
        )
    assert loss == 0
    assert max_abs(final, ref["plan_final_traj"]) <= 1e-4
    assert torch.all(final[..., 2] == 0)


def test_batch_of_two_equals_two_single_runs(
    weights: dict[str, torch.Tensor], ref: dict[str, Any]
) -> None:
    plan = loaded(weights)
    first = main_args(ref)
    second = list(plan2_args(ref))
    second[0] = second[0].flip(-1)  # a different camera feature, so h0 differs per sample
    second[1] = second[1].flip(1)
    both: list[Any] = [
        a + b if isinstance(a, list) else torch.cat([a, b])
        for a, b in zip(first, second, strict=True)
    ]
    with torch.no_grad():
        one, two, pair = plan.plan(*first), plan.plan(*second), plan.plan(*both)
    for field in ("cost_fc", "cost_fo", "selected_index", "selected_traj", "h0", "final_traj"):
        got = getattr(pair, field)
        assert torch.equal(got[:1], getattr(one, field)), field
        assert torch.equal(got[1:], getattr(two, field)), field


def test_deduplicated_cost_equals_cost_of_tiled_candidates(
    weights: dict[str, torch.Tensor], ref: dict[str, Any]
) -> None:
    plan = loaded(weights)
    cam, trajs, volume, occupied, hd_map, commands, target = plan2_args(ref)
    tiled = trajs[:, :600].repeat(1, 3, 1, 1)  # the official LEFT candidates
    with torch.no_grad():
        res = plan.plan(cam, trajs, volume, occupied, hd_map, commands, target)
        fc, fo = plan.cost_function(
            volume, tiled[..., :2], occupied, hd_map[:, :2], hd_map[:, 2:], target
        )
    assert torch.equal(res.cost_fc, fc)
    assert torch.equal(res.cost_fo, fo)


def test_unknown_command_scores_every_sample(
    weights: dict[str, torch.Tensor], ref: dict[str, Any]
) -> None:
    args = list(plan2_args(ref))
    args[5] = ["STOP"]
    with torch.no_grad():
        res = loaded(weights).plan(*args)
    total = res.cost_fc + res.cost_fo.sum(-1)
    assert res.selected_index.item() == total.argmin().item()
    assert torch.equal(res.selected_traj, args[1][:, res.selected_index.item()])


def test_training_loss_is_the_official_formula_and_reaches_the_weights(
    weights: dict[str, torch.Tensor], ref: dict[str, Any]
) -> None:
    plan = loaded(weights, train=True)
    cam, trajs, volume, occupied, hd_map, commands, target = main_args(ref)
    gt = ref["in_gt_trajectory"][:, 1:]
    loss, final = plan(cam, trajs, gt, volume, occupied.float(), hd_map, commands, target)
    assert isinstance(loss, torch.Tensor)
    loss.backward()
    for name in ("reduce_channel.0.layers.conv_down_project", "reduce_channel.3.layers.conv"):
        grad = plan.get_parameter(f"{name}.weight").grad
        assert grad is not None and grad.abs().sum() > 0, name
    for name in ("GRU.linear_ih", "GRU.linear_hh", "decoder.0"):
        grad = plan.get_parameter(f"{name}.weight").grad
        assert grad is not None and grad.abs().sum() > 0, name
    # Recompute the official loss on the tiled candidate set (RIGHT third x 3).
    with torch.no_grad():
        cand = trajs[:, 1200:].repeat(1, 3, 1, 1)
        lane, drivable = hd_map[:, :2], hd_map[:, 2:]
        fc, fo = plan.cost_function(volume, cand[..., :2], occupied.float(), lane, drivable, target)
        gfc, gfo = plan.cost_function(
            volume, gt[:, None, :, :2], occupied.float(), lane, drivable, target
        )
        l2 = ((cand[..., :2] - gt[:, None, :, :2]) ** 2).sum(-1).mean(-1)
        margin = torch.relu(torch.relu(gfo - fo).sum(-1) + (gfc - fc) + l2).max(-1).values.mean()
        weight = torch.tensor([10.0, 1.0])
        smooth = torch.nn.functional.smooth_l1_loss(final[..., :2], gt[..., :2], reduction="none")
        expected = margin * 0.5 + (smooth * weight).mean()
    assert loss.item() == expected.item()


def brute_force_divider(
    trajs: torch.Tensor, divider: torch.Tensor, dx: torch.Tensor
) -> torch.Tensor:
    """The official per-divider-cell distance, materialised (small inputs only)."""
    grid = BevGrid((-24.0, 24.0, 0.5), (-24.0, 24.0, 0.5))
    term = LaneDividerCost(grid, CostWeights())
    yi, xi = term.discretize(trajs)
    yx = torch.stack([yi, xi], dim=-1)[0]
    index = torch.nonzero(divider[0])
    if len(index) == 0:
        return torch.zeros(yx.shape[:2])
    dist = torch.sqrt((((yx[:, :, None] - index) * dx.flip(0)) ** 2).sum(-1)).min(-1).values
    return torch.where(dist > 1, 0.0, (1 - dist) ** 2)[None] * 10


@pytest.mark.parametrize("density", [0.0, 0.002, 0.05, 0.5])
def test_lane_divider_window_equals_all_cells_search(density: float) -> None:
    gen = torch.Generator().manual_seed(int(density * 1000))
    logits = torch.randn(1, 2, 96, 96, generator=gen)
    on = torch.rand(1, 96, 96, generator=gen) < density
    logits[:, 1] += torch.where(on, 5.0, -5.0)
    trajs = (torch.rand(1, 300, 6, 2, generator=gen) - 0.5) * 60  # some points off the grid
    grid = BevGrid(BOUND, BOUND)
    term = LaneDividerCost(grid, CostWeights())
    expected = brute_force_divider(trajs, binary_map(logits, strict=True), term.dx)
    assert torch.equal(term(trajs, logits), expected)


def test_lane_divider_on_a_200_grid_stays_small() -> None:
    bound = (-50.0, 50.0, 0.5)
    term = LaneDividerCost(BevGrid(bound, bound), CostWeights())
    logits = torch.zeros(1, 2, 200, 200)
    logits[:, 1, ::7] = 4.0  # a divider on every 7th row: ~5,700 cells
    trajs = (torch.rand(1, 1800, 6, 2, generator=torch.Generator().manual_seed(3)) - 0.5) * 40
    cost = term(trajs, logits)
    assert cost.shape == (1, 1800, 6)
    near = cost[cost > 0]
    assert near.numel() > 0 and near.max().item() <= 10.0


def test_polygon_cells_of_an_axis_aligned_box_are_half_open() -> None:
    r = np.array([44.416, 52.584, 52.584, 44.416])
    c = np.array([49.35, 49.35, 45.65, 45.65])
    cells = polygon_cells(r, c)
    rows, cols = np.arange(45, 53), np.arange(46, 50)
    expected = np.stack(np.meshgrid(rows, cols, indexing="ij"), -1).reshape(-1, 2)
    assert np.array_equal(cells, expected)  # row-major: the order the official sums in


def test_polygon_cells_of_a_triangle() -> None:
    cells = polygon_cells(np.array([0.0, 4.0, 4.0]), np.array([0.0, 0.0, 4.0]))
    # Below the diagonal c < r: rows 1..3, cols 0..r-1 (edges on r = 4 and c = r excluded).
    expected = [(r_, c_) for r_ in range(1, 4) for c_ in range(r_)]
    assert [tuple(x) for x in cells.tolist()] == expected


def test_bad_inputs_raise_data_errors(
    weights: dict[str, torch.Tensor], ref: dict[str, Any]
) -> None:
    plan: Any = loaded(weights).plan
    args = list(main_args(ref))
    with pytest.raises(DataError, match="hd_map"):
        plan(*args[:4], args[4][:, :3], *args[5:])
    with pytest.raises(DataError, match="1800"):
        plan(args[0], args[1][:, :900], *args[2:])
    with pytest.raises(DataError, match="commands"):
        plan(*args[:5], ["LEFT", "RIGHT"], args[6])
