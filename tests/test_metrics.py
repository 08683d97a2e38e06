"""Evaluation metrics against hand-computed values on tiny cases."""

from __future__ import annotations

import pytest
import torch

from sad_deploy.errors import DataError
from sad_deploy.sad.bev_grid import BevGrid
from sad_deploy.train.metrics import (
    EgoBox,
    IntersectionOverUnion,
    PanopticMetric,
    PlanningMetric,
    ego_footprint_cells,
)

# --- IoU -------------------------------------------------------------------------------------


def overlap_4x4() -> tuple[torch.Tensor, torch.Tensor]:
    """Pred class 1 on 4 cells, gt class 1 on 6 cells, 3 shared."""
    pred = torch.zeros(4, 4, dtype=torch.long)
    gt = torch.zeros(4, 4, dtype=torch.long)
    pred[0, 0:4] = 1
    gt[0, 1:4] = 1
    gt[1, 1:4] = 1
    return pred, gt


def test_iou_known_overlap() -> None:
    pred, gt = overlap_4x4()
    metric = IntersectionOverUnion(2)
    metric.update(pred[None, None, None], gt[None, None, None])
    # class 1: 3 / (4 + 6 - 3); class 0: 9 shared of 12 predicted and 10 true -> 9 / 13.
    assert metric.compute().tolist() == pytest.approx([9 / 13, 3 / 7])


def test_iou_accumulates_and_handles_ignore_and_absent() -> None:
    pred, gt = overlap_4x4()
    metric = IntersectionOverUnion(2)
    metric.update(pred, gt)
    metric.update(torch.ones(4, 4, dtype=torch.long), torch.ones(4, 4, dtype=torch.long))
    # class 1 now: tp 3 + 16, fp 1, fn 3 -> 19 / 23; class 0 keeps 9 / 13.
    assert metric.compute().tolist() == pytest.approx([9 / 13, 19 / 23])
    ignoring = IntersectionOverUnion(2, ignore_index=0)
    ignoring.update(pred, gt)
    assert ignoring.compute().tolist() == pytest.approx([3 / 7])
    absent = IntersectionOverUnion(2, absent_score=1.0)
    absent.update(torch.zeros(2, 2, dtype=torch.long), torch.zeros(2, 2, dtype=torch.long))
    assert absent.compute().tolist() == [1.0, 1.0]
    absent.reset()
    absent.update(torch.zeros(2, 2, dtype=torch.long), torch.ones(2, 2, dtype=torch.long))
    assert absent.compute().tolist() == [0.0, 0.0]


def test_iou_label_255_is_a_false_positive_for_the_predicted_class() -> None:
    pred = torch.tensor([1, 1, 0, 0])
    gt = torch.tensor([1, 255, 255, 0])
    metric = IntersectionOverUnion(2)
    metric.update(pred, gt)
    # class 1: tp 1, fp 1 (the 255 pixel); class 0: tp 1, fp 1.
    assert metric.compute().tolist() == pytest.approx([0.5, 0.5])


# --- Panoptic --------------------------------------------------------------------------------


def two_vehicles() -> tuple[torch.Tensor, torch.Tensor]:
    """6x6 frame: gt ids 1, 2 on 4 cells each; pred id 2 covers gt 1, pred 1 covers 3/4 of gt 2."""
    gt = torch.zeros(6, 6, dtype=torch.long)
    gt[0:2, 0:2] = 1
    gt[4:6, 4:6] = 2
    pred = torch.zeros(6, 6, dtype=torch.long)
    pred[0:2, 0:2] = 2
    pred[4, 4:6] = 1
    pred[5, 4] = 1
    return pred, gt


def test_panoptic_two_instances_known_matching() -> None:
    pred, gt = two_vehicles()
    metric = PanopticMetric()
    metric.update(pred[None, None], gt[None, None])
    scores = metric.compute()
    # Vehicles: both matched, IoU 1 and 3/4. Background: 28 shared of 29 predicted, 28 true.
    assert scores.true_positive.tolist() == [1.0, 2.0]
    assert scores.false_positive.tolist() == [0.0, 0.0]
    assert scores.false_negative.tolist() == [0.0, 0.0]
    assert scores.pq[1].item() == pytest.approx(1.75 / 2)
    assert scores.sq[1].item() == pytest.approx(1.75 / 2)
    assert scores.rq[1].item() == 1.0
    assert scores.pq[0].item() == pytest.approx(28 / 29)


def test_panoptic_unmatched_segments() -> None:
    pred, gt = two_vehicles()
    pred[gt == 2] = 0  # gt 2 is now missed
    pred[3, 0:2] = 3  # a spurious vehicle
    gt[5, 0] = 3  # a one-cell vehicle touched by nothing but background
    metric = PanopticMetric()
    metric.update(pred[None, None], gt[None, None])
    scores = metric.compute()
    assert scores.true_positive[1].item() == 1.0
    assert scores.false_negative[1].item() == 2.0
    assert scores.false_positive[1].item() == 1.0
    assert scores.pq[1].item() == pytest.approx(1.0 / (1 + 0.5 + 1.0))


def test_panoptic_temporal_consistency() -> None:
    gt = torch.zeros(1, 3, 4, 4, dtype=torch.long)
    gt[0, :, 1:3, 1:3] = 1
    pred = gt.clone()
    pred[0, 1][pred[0, 1] == 1] = 2  # same place, another id in frame 1
    consistent = PanopticMetric()
    consistent.update(pred, gt)
    scores = consistent.compute()
    # Frame 0 TP; frame 1 switches id: FN + FP; frame 2 switches back: FN + FP again.
    assert scores.true_positive[1].item() == 1.0
    assert scores.false_positive[1].item() == 2.0
    assert scores.false_negative[1].item() == 2.0
    assert scores.pq[1].item() == pytest.approx(1.0 / 3.0)
    lenient = PanopticMetric(temporally_consistent=False)
    lenient.update(pred, gt)
    assert lenient.compute().pq[1].item() == pytest.approx(1.0)


def test_panoptic_half_overlap_is_not_a_match() -> None:
    gt = torch.zeros(1, 1, 2, 4, dtype=torch.long)
    gt[0, 0, 0, 0:2] = 1
    pred = torch.zeros_like(gt)
    pred[0, 0, 0, 1:3] = 1  # IoU exactly 1/3
    pred2 = torch.zeros_like(gt)
    pred2[0, 0, 0, 0:2] = 1
    pred2[0, 0, 1, 0:2] = 1  # IoU exactly 0.5: no match, as the official float32 arithmetic gives
    for p in (pred, pred2):
        metric = PanopticMetric()
        metric.update(p, gt)
        scores = metric.compute()
        assert scores.true_positive[1].item() == 0.0
        assert (scores.false_positive[1].item(), scores.false_negative[1].item()) == (1.0, 1.0)


# --- Planning --------------------------------------------------------------------------------


def straight(forward_step: float = 2.0, lateral: float = 0.0) -> torch.Tensor:
    """(1, 6, 3) trajectory moving ``forward_step`` m ahead per step at a fixed lateral offset."""
    traj = torch.zeros(1, 6, 3)
    traj[0, :, 0] = lateral
    traj[0, :, 1] = torch.arange(1, 7, dtype=torch.float32) * forward_step
    return traj


def free_occupancy() -> torch.Tensor:
    return torch.zeros(1, 6, 200, 200, dtype=torch.bool)


def test_ego_footprint_cells_by_hand() -> None:
    cells = ego_footprint_cells(BevGrid(), EgoBox())
    # Forward corners -1.542 and 2.542 m -> rows 96.42..104.58;
    # lateral +-0.925 m -> cols 97.65..101.35.
    assert cells[:, 0].unique().tolist() == list(range(97, 105))
    assert cells[:, 1].unique().tolist() == list(range(98, 102))
    assert cells.shape == (32, 2)


def test_l2_of_a_trajectory_one_metre_off() -> None:
    metric = PlanningMetric()
    metric.update(straight(lateral=1.0), straight(), free_occupancy())
    scores = metric.compute()
    assert scores.l2.tolist() == pytest.approx([1.0] * 6)
    assert scores.horizons()["plan_L2_3s"] == pytest.approx(1.0)
    assert scores.obj_col.sum().item() == 0.0 and scores.obj_box_col.sum().item() == 0.0


def test_collision_on_an_occupied_cell_and_horizon_means() -> None:
    occupancy = free_occupancy()
    gt = straight(lateral=-5.0)  # gt path 5 m to the left, clear of the object
    pred = straight()
    # Step 2 (1.5 s): pred point at y = 6 m -> row (6 + 49.75) / 0.5 = 111, col 99.
    occupancy[0, 2, 111, 99] = True
    metric = PlanningMetric()
    metric.update(pred, gt, occupancy)
    scores = metric.compute()
    assert scores.obj_col.tolist() == [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
    assert scores.obj_box_col.tolist() == [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
    assert scores.at(1.0)["obj_box_col"] == 0.0
    assert scores.at(2.0)["obj_box_col"] == pytest.approx(0.25)
    assert scores.at(3.0)["obj_col"] == pytest.approx(1 / 6)
    # A second, collision-free sample halves the rates.
    metric.update(pred, gt, free_occupancy())
    assert metric.compute().obj_col[2].item() == pytest.approx(0.5)


def test_box_hits_what_the_point_misses_and_lateral_flip() -> None:
    occupancy = free_occupancy()
    pred = straight()
    # Step 0: y = 2 m -> box rows 101..108; col 101 is the ego's left edge cell (+0.5..1.0 m left).
    occupancy[0, 0, 105, 101] = True
    # Step 1: an object 2 m to the right (x = +2) lies in col (-2 + 49.75) / 0.5 -> 95.
    occupancy[0, 1, 107, 95] = True
    metric = PlanningMetric()
    metric.update(pred, straight(lateral=-10.0), occupancy)
    metric.update(straight(lateral=2.0), straight(lateral=-10.0), occupancy)
    scores = metric.compute()
    # Sample 1 (x = 0): box hit at step 0 only. Sample 2 (x = +2): point and box hit at step 1.
    assert scores.obj_box_col.tolist()[:2] == [0.5, 0.5]
    assert scores.obj_col.tolist()[:2] == [0.0, 0.5]


def test_ground_truth_collisions_are_excluded() -> None:
    occupancy = free_occupancy()
    occupancy[0, 3, 115, 99] = True  # on the path at step 3 (y = 8 m -> row 115)
    metric = PlanningMetric()
    metric.update(straight(), straight(), occupancy)
    scores = metric.compute()
    assert scores.obj_col.sum().item() == 0.0 and scores.obj_box_col.sum().item() == 0.0


def test_out_of_grid_points_skip_obj_col_but_box_clamps_to_border() -> None:
    occupancy = free_occupancy()
    occupancy[0, 0, 199, 99] = True
    far = straight(forward_step=60.0)  # y = 60 m at step 0: beyond the 50 m grid edge
    metric = PlanningMetric()
    metric.update(far, straight(lateral=-10.0), occupancy)
    scores = metric.compute()
    assert scores.obj_col[0].item() == 0.0
    assert scores.obj_box_col[0].item() == 1.0


def test_planning_metric_shape_checks() -> None:
    metric = PlanningMetric()
    with pytest.raises(DataError, match="trajectories"):
        metric.update(torch.zeros(1, 4, 3), torch.zeros(1, 4, 3), torch.zeros(1, 4, 200, 200))
    with pytest.raises(DataError, match="occupancy"):
        metric.update(straight(), straight(), torch.zeros(1, 6, 100, 100))
    with pytest.raises(DataError, match="no samples"):
        metric.compute()
    metric.update(straight(), straight(), free_occupancy())
    with pytest.raises(DataError, match="horizon"):
        metric.compute().at(4.0)


@pytest.mark.parametrize(
    ("grid", "ego"),
    [
        (BevGrid(), EgoBox()),
        (
            BevGrid((-30.0, 30.0, 0.25), (-20.0, 20.0, 0.4)),
            EgoBox(width=2.1, length=5.3, rear_offset=0.0),
        ),
        (
            BevGrid((-10.0, 10.0, 1.0), (-10.0, 10.0, 1.0)),
            EgoBox(width=1.3, length=3.7, rear_offset=0.8),
        ),
    ],
)
def test_footprint_matches_an_independent_point_in_polygon(grid: BevGrid, ego: EgoBox) -> None:
    from matplotlib.path import Path

    (bx0, bx1), (dx0, dx1) = grid.first_centre, grid.step
    fwd = [-ego.length / 2 + ego.rear_offset, ego.length / 2 + ego.rear_offset]
    lat = [-ego.width / 2, ego.width / 2]
    corners = [
        ((f - bx0) / dx0, (la - bx1) / dx1)
        for f, la in [(fwd[0], lat[1]), (fwd[1], lat[1]), (fwd[1], lat[0]), (fwd[0], lat[0])]
    ]
    rows, cols = torch.meshgrid(
        torch.arange(grid.shape[0]), torch.arange(grid.shape[1]), indexing="ij"
    )
    points = torch.stack([rows.flatten(), cols.flatten()], dim=1).double().numpy()
    inside = torch.from_numpy(Path(corners).contains_points(points)).view(grid.shape)
    expected = inside.nonzero().tolist()
    assert ego_footprint_cells(grid, ego).tolist() == expected


def test_iou_matches_per_class_masks_on_random_maps() -> None:
    torch.manual_seed(3)
    metric = IntersectionOverUnion(3)
    preds = [torch.randint(0, 3, (2, 5, 5)) for _ in range(3)]
    gts = [torch.randint(0, 3, (2, 5, 5)) for _ in range(3)]
    for p, g in zip(preds, gts, strict=True):
        metric.update(p, g)
    pred, gt = torch.cat(preds), torch.cat(gts)
    expected = [((pred == c) & (gt == c)).sum() / ((pred == c) | (gt == c)).sum() for c in range(3)]
    assert metric.compute().tolist() == pytest.approx([float(e) for e in expected])
