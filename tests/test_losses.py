"""Training losses: hand-computed values, top-k selection, discounts, and toy optimisation."""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest
import torch

from sad_deploy.errors import ConfigError, DataError
from sad_deploy.train.losses import (
    SAD_HDMAP_ELEMENTS,
    HDMapElement,
    UncertaintyWeighting,
    hdmap_loss,
    max_margin_loss,
    planning_loss,
    segmentation_loss,
    sequence_discounts,
    top_k_mean,
    trajectory_l1_loss,
    uncertainty_weighted,
)


def softplus(a: float) -> float:
    return math.log1p(math.exp(a))


def two_class_logits(margins: list[float], h: int, w: int) -> torch.Tensor:
    """(1, 1, 2, h, w) logits whose class-1 minus class-0 margin per pixel is ``margins``."""
    z = torch.zeros(1, 1, 2, h, w)
    z[0, 0, 1] = torch.tensor(margins).view(h, w)
    return z


def test_top_k_keeps_the_hardest_pixels() -> None:
    # Target 0 everywhere: per-pixel CE = softplus(margin) = log 2, 1.31, 2.13, 3.05.
    logits = two_class_logits([0.0, 1.0, 2.0, 3.0], 2, 2)
    target = torch.zeros(1, 1, 1, 2, 2, dtype=torch.long)
    half = segmentation_loss(logits, target, [1.0, 1.0], n_present=1, top_k_ratio=0.5)
    assert half.item() == pytest.approx((softplus(3.0) + softplus(2.0)) / 2, rel=1e-6)
    quarter = segmentation_loss(logits, target, [1.0, 1.0], n_present=1, top_k_ratio=0.25)
    assert quarter.item() == pytest.approx(softplus(3.0), rel=1e-6)
    full = segmentation_loss(logits, target, [1.0, 1.0], n_present=1, top_k_ratio=None)
    assert full.item() == pytest.approx(sum(softplus(a) for a in range(4)) / 4, rel=1e-6)


def test_top_k_is_per_frame() -> None:
    loss = torch.tensor([[1.0, 9.0, 2.0, 3.0], [5.0, 0.0, 4.0, 8.0]])
    # k = 2 per row: (9 + 3) and (8 + 5), then the mean over all kept entries.
    assert top_k_mean(loss, 0.5).item() == pytest.approx((9 + 3 + 8 + 5) / 4)


def test_class_weights_and_ignore_index() -> None:
    logits = two_class_logits([0.0, 0.0, 0.0, 0.0], 2, 2)
    target = torch.tensor([0, 1, 255, 1]).view(1, 1, 1, 2, 2)
    loss = segmentation_loss(logits, target, [1.0, 2.0], n_present=1, top_k_ratio=None)
    # Pixels: log2 * 1, log2 * 2, 0 (ignored but still averaged over), log2 * 2.
    assert loss.item() == pytest.approx(5 * math.log(2) / 4, rel=1e-6)


def test_future_frames_are_discounted() -> None:
    logits = torch.zeros(2, 4, 3, 2, 2)
    target = torch.zeros(2, 4, 2, 2, dtype=torch.long)
    loss = segmentation_loss(
        logits, target, [1.0, 1.0, 1.0], n_present=2, future_discount=0.9, top_k_ratio=0.25
    )
    assert loss.item() == pytest.approx(math.log(3) * (1 + 1 + 0.9 + 0.81) / 4, rel=1e-6)
    d = sequence_discounts(9, 3, 0.95, like=torch.zeros(()))
    expected = [1.0, 1.0, 1.0] + [0.95**t for t in range(1, 7)]
    assert d.tolist() == pytest.approx(expected)


def test_hdmap_loss_top_k_only_on_lane_divider() -> None:
    torch.manual_seed(0)
    logits = torch.randn(2, 4, 4, 4)
    target = torch.randint(0, 2, (2, 2, 4, 4))
    got = hdmap_loss(logits, target)
    lane_pixels = torch.nn.functional.cross_entropy(
        logits[:, 0:2], target[:, 0], weight=torch.tensor([1.0, 5.0]), reduction="none"
    ).flatten(1)
    lane = lane_pixels.sort(dim=1, descending=True).values[:, :4].mean()
    area = torch.nn.functional.cross_entropy(logits[:, 2:4], target[:, 1], reduction="none").mean()
    assert got.item() == pytest.approx((lane + area).item(), rel=1e-6)
    weighted = hdmap_loss(
        logits,
        target,
        (HDMapElement("lane_divider", (1.0, 5.0), 0.25, 2.0), SAD_HDMAP_ELEMENTS[1]),
    )
    assert weighted.item() == pytest.approx((2 * lane + area).item(), rel=1e-6)


def test_max_margin_hand_example() -> None:
    # B = 1, N = 2 candidates, T = 2 steps.
    cost_fo = torch.tensor([[[1.0, 2.0], [4.0, 0.0]]])
    cost_fc = torch.tensor([[1.0, 3.0]])
    gt_fo = torch.tensor([[[2.0, 2.0]]])
    gt_fc = torch.tensor([[2.0]])
    gt = torch.zeros(1, 2, 3)
    trajs = torch.zeros(1, 2, 2, 3)
    trajs[0, 0, :, 0] = 1.0  # 1 m off at both steps: mean sq = 1
    trajs[0, 1, 1, 1] = 3.0  # 3 m off at one step: mean sq = 4.5
    got = max_margin_loss(cost_fo, cost_fc, gt_fo, gt_fc, trajs, gt)
    n0 = 1.0 + 0.0 + (2.0 - 1.0) + 1.0
    n1 = 0.0 + 2.0 + (2.0 - 3.0) + 4.5
    assert n1 > n0 and got.item() == pytest.approx(n1)
    # The outer relu clips a candidate whose margin is negative; the max picks the worst one.
    low = max_margin_loss(cost_fo + 10, cost_fc + 10, gt_fo, gt_fc, trajs * 0, gt)
    assert low.item() == 0.0


def test_trajectory_l1_weights_and_planning_total() -> None:
    gt = torch.zeros(1, 2, 3)
    pred = torch.tensor([[[0.5, 0.0, 0.0], [0.0, 3.0, 0.0]]])
    # smooth-L1: 0.5 * 0.5^2 = 0.125 on x (weight 10), 3 - 0.5 = 2.5 on y (weight 1).
    expected = (10 * 0.125 + 2.5) / 4
    assert trajectory_l1_loss(pred, gt).item() == pytest.approx(expected)
    total = planning_loss(torch.tensor(2.0), pred, gt)
    assert total.item() == pytest.approx(0.5 * 2.0 + expected)


def test_uncertainty_weighting_value_and_gradient() -> None:
    weighting = UncertaintyWeighting()
    names = {name for name, _ in weighting.named_parameters()}
    assert names == {
        "segmentation_weight",
        "pedestrian_weight",
        "hdmap_weight",
        "planning_weight",
        "depths_weight",
    }
    seg_w, plan_w = weighting.log_weight("segmentation"), weighting.log_weight("planning")
    with torch.no_grad():
        seg_w.fill_(0.3)
        plan_w.fill_(-0.7)
    losses = {"segmentation": torch.tensor(2.0), "planning": torch.tensor(5.0)}
    total = weighting(losses)
    expected = 2.0 / (2 * math.exp(0.3)) + 0.15 + 5.0 / (2 * math.exp(-0.7)) - 0.35
    assert total.item() == pytest.approx(expected, rel=1e-6)
    total.backward()
    seg_grad, plan_grad = seg_w.grad, plan_w.grad
    assert seg_grad is not None and plan_grad is not None
    assert seg_grad.item() == pytest.approx(-2.0 / (2 * math.exp(0.3)) + 0.5, rel=1e-6)
    assert plan_grad.item() == pytest.approx(-5.0 / (2 * math.exp(-0.7)) + 0.5, rel=1e-6)
    assert weighting.log_weight("pedestrian").grad is None
    terms = weighting.terms(losses)
    assert set(terms) == {
        "segmentation",
        "segmentation_uncertainty",
        "planning",
        "planning_uncertainty",
    }
    w = torch.tensor(0.3)
    assert uncertainty_weighted(torch.tensor(2.0), w).item() == pytest.approx(
        (terms["segmentation"] + terms["segmentation_uncertainty"]).item()
    )


def descend(
    params: list[torch.Tensor], loss_fn: Callable[[], torch.Tensor], steps: int = 20
) -> tuple[float, float]:
    """Loss before and after a few Adam steps."""
    opt = torch.optim.Adam(params, lr=0.1)
    first = loss_fn().item()
    for _ in range(steps):
        opt.zero_grad()
        loss_fn().backward()
        opt.step()
    return first, loss_fn().item()


def test_optimisation_reduces_each_loss() -> None:
    torch.manual_seed(1)
    seg_logits = torch.randn(1, 4, 2, 4, 4, requires_grad=True)
    seg_target = torch.randint(0, 2, (1, 4, 1, 4, 4))
    before, after = descend(
        [seg_logits], lambda: segmentation_loss(seg_logits, seg_target, [1.0, 2.0], n_present=2)
    )
    assert after < 0.5 * before

    map_logits = torch.randn(1, 4, 4, 4, requires_grad=True)
    map_target = torch.randint(0, 2, (1, 2, 4, 4))
    before, after = descend([map_logits], lambda: hdmap_loss(map_logits, map_target))
    assert after < 0.5 * before

    cost_fo = torch.zeros(1, 3, 2, requires_grad=True)
    cost_fc = torch.zeros(1, 3, requires_grad=True)
    trajs = torch.randn(1, 3, 2, 3)
    gt_traj = torch.zeros(1, 2, 3)
    gt_fo, gt_fc = torch.ones(1, 1, 2), torch.ones(1, 1)
    before, after = descend(
        [cost_fo, cost_fc],
        lambda: max_margin_loss(cost_fo, cost_fc, gt_fo, gt_fc, trajs, gt_traj),
    )
    assert after < before

    refined = torch.randn(2, 6, 3, requires_grad=True)
    gt = torch.randn(2, 6, 3)
    before, after = descend([refined], lambda: trajectory_l1_loss(refined, gt))
    assert after < 0.5 * before

    weighting = UncertaintyWeighting(("segmentation",))
    before, after = descend(
        list(weighting.parameters()), lambda: weighting({"segmentation": torch.tensor(3.0)})
    )
    assert after < before


def test_bad_inputs_raise_project_errors() -> None:
    with pytest.raises(DataError, match="one channel"):
        segmentation_loss(torch.zeros(1, 3, 2, 4, 4), torch.zeros(1, 3, 2, 4, 4), [1.0, 1.0])
    with pytest.raises(DataError, match="n_present"):
        segmentation_loss(torch.zeros(1, 2, 2, 4, 4), torch.zeros(1, 2, 4, 4), [1.0, 1.0])
    with pytest.raises(ConfigError, match="class weights"):
        segmentation_loss(torch.zeros(1, 3, 2, 4, 4), torch.zeros(1, 3, 4, 4), [1.0, 1.0, 1.0])
    with pytest.raises(ConfigError, match="keeps no pixel"):
        top_k_mean(torch.ones(1, 3), 0.25)
    with pytest.raises(DataError, match="elements"):
        hdmap_loss(torch.zeros(1, 2, 4, 4), torch.zeros(1, 2, 4, 4))
    with pytest.raises(ConfigError, match="no uncertainty weight"):
        UncertaintyWeighting(("segmentation",))({"depths": torch.tensor(1.0)})


def test_segmentation_loss_matches_a_sorted_reference_on_random_data() -> None:
    torch.manual_seed(4)
    logits = torch.randn(2, 5, 3, 6, 6)
    target = torch.randint(0, 3, (2, 5, 1, 6, 6))
    target[0, 1, 0, 2, 2] = 255
    weights = torch.tensor([1.0, 2.0, 0.5])
    got = segmentation_loss(logits, target, weights, n_present=3, future_discount=0.8)
    rows = []
    for b in range(2):
        for s in range(5):
            pixel = torch.nn.functional.cross_entropy(
                logits[b, s][None], target[b, s], weight=weights, ignore_index=255, reduction="none"
            ).flatten() * (0.8 ** max(0, s - 2))
            rows.append(pixel.sort(descending=True).values[:9])
    assert got.item() == pytest.approx(torch.stack(rows).mean().item(), rel=1e-6)
