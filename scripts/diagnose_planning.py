"""Where the tiny model's plan error comes from, on the held-out synthetic set.

    .venv/bin/python scripts/diagnose_planning.py --weights models/tiny/weights.safetensors \
        --n-samples 60 --seed 1 --cache-dir runs/cache

Per sample it measures (mean L2 over the 6 future points, metres):

* ``oracle``: the commanded candidate nearest the gt (the best any selection could do);
* ``select_gt_inputs``: the cost function's argmin with the gt occupancy and gt map (the
  training-time inputs) and the model's cost volume; ``select_pred``: the same with the model's
  own occupancy and map (evaluation); ``final``: the SGRU-refined plan (evaluation);
  ``refine_oracle``: the SGRU refinement of the oracle candidate (what ``final`` would be if
  the selection were perfect);
* ``select_target_volume`` / ``select_zero_volume``: the argmin with the gt occupancy and map
  and, instead of the model's volume, the cost-volume training target (radius 4 m) / a zero
  volume: what a perfectly learned volume could give, and what the hand-written terms alone do;
* ``cost_volume_in_range``: the fraction of future cost-volume cells inside (0, 1), the only
  range in which the clamped volume term of the cost changes (and passes a gradient);
  ``volume_at_gt``: the mean raw volume at the cells where the cost reads the gt points (the
  cost-volume target is 0 there and 1 beyond the radius);
* ``select_end_minus_gt_end``: the selected candidate's last forward coordinate minus the gt's
  (negative: the selection is too slow), with predicted inputs;
* ``gap_<term>``: that cost term of the selected candidate minus that of the oracle candidate,
  with predicted inputs (negative: the term favours the selection over the oracle);
  ``gap_prior``: the same for the ego-motion prior (0 when the head has none).

It prints the means as JSON.
"""

from __future__ import annotations

import argparse
import json

import torch

from sad_deploy.data.synthetic import collate
from sad_deploy.sad import build_model, load_checkpoint
from sad_deploy.sad.cost import CostFunction
from sad_deploy.sad.model import SAD
from sad_deploy.sad.planning import split_hd_map
from sad_deploy.train.cache import CachedDataset, scene_config_for
from sad_deploy.train.losses import cost_volume_target
from sad_deploy.train.schedule import (
    Batch,
    forward_batch,
    gt_cost_cells,
    gt_occupancy,
    oracle_candidates,
    past_egomotion,
)

# Term name -> (clamp range, reader of the term) in CostFunction's order.
TERMS = {
    "safety": (0.0, lambda f, t, v, o, hd, g: f.safetycost(t, o)),
    "headway": (0.0, lambda f, t, v, o, hd, g: f.headwaycost(t, o, split_hd_map(hd)[1])),
    "divider": (0.0, lambda f, t, v, o, hd, g: f.lrdividercost(t, split_hd_map(hd)[0])),
    "comfort": (0.0, lambda f, t, v, o, hd, g: f.comfortcost(t)),
    "progress": (-100.0, lambda f, t, v, o, hd, g: f.progresscost(t, g)),
    "rule": (0.0, lambda f, t, v, o, hd, g: f.rulecost(t, split_hd_map(hd)[1])),
    "volume": (0.0, lambda f, t, v, o, hd, g: f.costvolume(t, v)),
}


def cost_terms(
    cost: CostFunction,
    traj: torch.Tensor,
    inputs: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor],
) -> dict[str, float]:
    """Each clamped cost term of one (1, T, 3) trajectory, summed over time (as in the cost)."""
    mirrored = traj[:, None, :, :2] * torch.tensor([-1.0, 1.0], device=traj.device)
    return {
        name: float(torch.clamp(read(cost, mirrored, *inputs), low, 100.0).sum())
        for name, (low, read) in TERMS.items()
    }


def _mean_l2(traj: torch.Tensor, gt: torch.Tensor) -> float:
    return float((traj[..., :2] - gt[..., :2]).norm(dim=-1).mean())


def _prior_gap(model: SAD, chosen: torch.Tensor, oracle: torch.Tensor, ego: torch.Tensor) -> float:
    """The ego-motion prior of the chosen minus the oracle (1, T, 3) trajectory; 0 without one."""
    prior = model.planning.ego_prior
    if prior is None:
        return 0.0
    return float(prior(chosen[:, None, :, :2], ego) - prior(oracle[:, None, :, :2], ego))


def diagnose_sample(model: SAD, batch: Batch) -> dict[str, float]:
    """The measures of one collated sample (see the module docstring)."""
    p = model.receptive_field
    trajs, gt = batch["sample_trajectory"], batch["gt_trajectory"]
    target, hd_gt = batch["target_point"], batch["hdmap"]
    assert isinstance(trajs, torch.Tensor) and isinstance(gt, torch.Tensor)
    assert isinstance(target, torch.Tensor) and isinstance(hd_gt, torch.Tensor)
    with torch.no_grad():
        out = forward_batch(model, batch)
        seg, ped, hd = out["segmentation"], out["pedestrian"], out["hdmap"]
        cam, volume = out["cam_front"], out["costvolume"]
        assert seg is not None and ped is not None and hd is not None
        assert cam is not None and volume is not None
        occupancy = (seg[:, p:].argmax(dim=2) == 1) | (ped[:, p:].argmax(dim=2) == 1)
        commands = list(batch["command"])
        args = (cam, trajs[:, :, 1:], volume[:, p:])
        ego = past_egomotion(model, batch)
        pred = model.planning.plan(*args, occupancy, hd, commands, target, ego)
        with_gt = model.planning.plan(
            *args, gt_occupancy(batch, p), hd_gt.float(), commands, target, ego
        )
    future = volume[:, p:]
    cells, cell_size = gt_cost_cells(model, batch)
    shape = (int(future.shape[-2]), int(future.shape[-1]))
    ideal = cost_volume_target(cells, shape, cell_size, 4.0)
    with torch.no_grad():
        ideal_plan, zero_plan = (
            model.planning.plan(
                cam,
                trajs[:, :, 1:],
                v,
                gt_occupancy(batch, p),
                hd_gt.float(),
                commands,
                target,
                ego,
            )
            for v in (ideal, torch.zeros_like(ideal))
        )
    oracle = oracle_candidates(model, batch)
    with torch.no_grad():
        refined_oracle = model.planning.refine(oracle, pred.h0, target)
    at_gt = future[0, torch.arange(cells.shape[1]), cells[0, :, 0], cells[0, :, 1]]
    inputs = (future, occupancy, hd, target)
    chosen = cost_terms(model.planning.cost_function, pred.selected_traj, inputs)
    best = cost_terms(model.planning.cost_function, oracle, inputs)
    return {
        "oracle": _mean_l2(oracle, gt[:, 1:]),
        "select_gt_inputs": _mean_l2(with_gt.selected_traj, gt[:, 1:]),
        "select_pred": _mean_l2(pred.selected_traj, gt[:, 1:]),
        "select_target_volume": _mean_l2(ideal_plan.selected_traj, gt[:, 1:]),
        "select_zero_volume": _mean_l2(zero_plan.selected_traj, gt[:, 1:]),
        "final": _mean_l2(pred.final_traj, gt[:, 1:]),
        "refine_oracle": _mean_l2(refined_oracle, gt[:, 1:]),
        "cost_volume_in_range": float(((future > 0) & (future < 1)).float().mean()),
        "volume_at_gt": float(at_gt.mean()),
        "select_end_minus_gt_end": float(pred.selected_traj[0, -1, 1] - gt[0, -1, 1]),
        **{f"gap_{name}": chosen[name] - best[name] for name in TERMS},
        "gap_prior": _prior_gap(model, pred.selected_traj, oracle, ego),
    }


def main() -> None:
    """Parse the arguments, run every sample, print the means."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", default="models/tiny/weights.safetensors")
    parser.add_argument("--n-samples", type=int, default=60)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--cache-dir", default=None)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)
    model = build_model("tiny")
    load_checkpoint(model, args.weights)
    model.eval()
    data = CachedDataset(scene_config_for(model.cfg), args.n_samples, args.seed, args.cache_dir)
    sums: dict[str, float] = {}
    for i in range(len(data)):
        for key, value in diagnose_sample(model, collate([data[i]])).items():
            sums[key] = sums.get(key, 0.0) + value
    print(json.dumps({k: v / len(data) for k, v in sums.items()}, indent=1))


if __name__ == "__main__":
    main()
