"""Adapter modules: SAD's host stages as leaf modules, and the roots the tracer runs.

The host stages (lift, splat, temporal fusion, ego-pose channels, trajectory cost and selection)
wrap the model's own Python functions; the tracer keeps them as leaves and maps each to its
host op (``handlers_host``). Run eagerly, each computes what the model computes, bitwise:

* ``LiftFeatures``: the model's ``lift_features`` with channels first (B*S*N, C, D, h, w).
* ``SplatFrames``: ``splat_sequence`` with discount 0 (0 * y + x == x), i.e. the per-frame
  voxel sums of the ego-warped points; ``TemporalFusion`` then applies the model's
  ``fused = fused * discount + frame`` recursion.
* ``TrajectoryCost``: ``CostFunction`` on class-1 probabilities of the hd-map heads, thresholded
  as ``binary_map`` does, returning C_fc + sum_t C_fo (the planner's selection total).
* ``EgoMotionPrior``: the head's opt-in ``motion_prior.EgoPrior`` term, added to that total.

``SADTraceRoot`` is SAD.forward followed by SAD.planning's inference path, written against
these stages (the model's ``perceive`` computes geometry, lift and splat in one method, which a
tracer cannot map to host ops piece by piece). It registers the model's children under their
own names, so node and parameter names are the model's module paths.
"""

from __future__ import annotations

import torch
from torch import nn

from sad_deploy.errors import TraceError
from sad_deploy.sad.cost import CostFunction
from sad_deploy.sad.decoder import Decoder
from sad_deploy.sad.distribution import DistributionModule
from sad_deploy.sad.encoder import Encoder
from sad_deploy.sad.future import FuturePrediction
from sad_deploy.sad.liftsplat import (
    egomotion_channels,
    frustum_to_ego,
    lift_features,
    splat_sequence,
)
from sad_deploy.sad.model import SAD
from sad_deploy.sad.motion_prior import EgoPrior
from sad_deploy.sad.neurons import reset_neurons
from sad_deploy.sad.planning import Planning, split_hd_map

Tensor = torch.Tensor


class LiftFeatures(nn.Module):
    """softmax_D(depth) (x) features: (M, C, h, w), (M, D, h, w) -> (M, C, D, h, w)."""

    def forward(self, features: Tensor, depth: Tensor) -> Tensor:
        return lift_features(features, depth).permute(0, 4, 1, 2, 3)


class SplatFrames(nn.Module):
    """Frustum geometry, ego warp to the present frame and voxel sums, per frame (no fusion)."""

    def __init__(self, model: SAD) -> None:
        super().__init__()
        self.cfg = model.cfg
        # Held unregistered: they stay the model's parameters, named once.
        self._geometry = (
            model.frustum,
            model.bev_resolution,
            model.bev_start_position,
            model.bev_dimension,
        )

    def forward(
        self, lifted: Tensor, intrinsics: Tensor, extrinsics: Tensor, egomotion: Tensor
    ) -> Tensor:
        frustum, *grid = self._geometry
        b, s, n = intrinsics.shape[:3]
        _, c, d, h, w = lifted.shape
        geometry = frustum_to_ego(
            frustum, intrinsics.reshape(b * s, n, 3, 3), extrinsics.reshape(b * s, n, 4, 4)
        )
        points = lifted.permute(0, 2, 3, 4, 1).reshape(b, s, n, d, h, w, c)
        bev = (grid[0], grid[1], grid[2])
        return splat_sequence(points, geometry.view(b, s, n, d, h, w, 3), egomotion, bev, 0.0)


class TemporalFusion(nn.Module):
    """Leaky sum over frames: y_0 = x_0, y_s = y_{s-1} * discount + x_s (axis 1)."""

    def __init__(self, discount: float) -> None:
        super().__init__()
        self.discount = discount

    def forward(self, frames: Tensor) -> Tensor:
        fused = torch.zeros_like(frames[:, 0])
        out = []
        for s in range(frames.shape[1]):
            fused = fused * self.discount + frames[:, s]
            out.append(fused)
        return torch.stack(out, dim=1)


class EgoPoseChannels(nn.Module):
    """Append the ego motion of the previous frame as 6 channels (zeros for frame 0)."""

    def forward(self, bev: Tensor, egomotion: Tensor) -> Tensor:
        channels = egomotion_channels(egomotion, (bev.shape[-2], bev.shape[-1]))
        return torch.cat([bev, channels], dim=-3)


class TrajectoryCost(nn.Module):
    """C_fc + sum_t C_fo of the ST-P3 cost for (B, M, T, 2) candidates -> (B, M)."""

    def __init__(self, model: SAD) -> None:
        super().__init__()
        self.cfg = model.cfg
        self._cost: tuple[CostFunction] = (model.planning.cost_function,)

    def forward(
        self,
        trajs: Tensor,
        costvolume: Tensor,
        occupancy: Tensor,
        lane_divider: Tensor,
        drivable: Tensor,
        target_point: Tensor,
    ) -> Tensor:
        # binary_map's thresholds; a 1-channel map is then used as given.
        lane = lane_divider.masked_fill(lane_divider <= 0.5, 0).unsqueeze(1)
        area = drivable.masked_fill(drivable < 0.5, 0).unsqueeze(1)
        fc, fo = self._cost[0](costvolume, trajs, occupancy, lane, area, target_point)
        total: Tensor = fc + fo.sum(dim=-1)
        return total


class EgoMotionPrior(nn.Module):
    """The planning head's ego-motion prior: (B, M, T, 2) candidates, (B, S, 6) -> (B, M)."""

    def __init__(self, prior: EgoPrior) -> None:
        super().__init__()
        self.prior = prior

    def forward(self, trajs: Tensor, egomotion: Tensor) -> Tensor:
        return self.prior(trajs, egomotion)


class TrajectorySelect(nn.Module):
    """(B, M, T, K) candidates, (B, M) cost -> (cheapest candidate (B, T, K), its index (B,))."""

    def forward(self, trajs: Tensor, cost: Tensor) -> tuple[Tensor, Tensor]:
        index = cost.argmin(dim=-1)
        return trajs[torch.arange(trajs.shape[0]), index], index


class PerceptionTraceRoot(nn.Module):
    """SAD.forward with the host stages as leaves; outputs the model's output keys."""

    # The model's children, registered under their own names by __init__.
    encoder: Encoder
    present_distribution: DistributionModule
    future_prediction: FuturePrediction
    decoder: Decoder
    planning: Planning

    def __init__(self, model: SAD) -> None:
        super().__init__()
        self.cfg = model.cfg
        for name, child in model.named_children():
            self.add_module(name, child)
        self._model = (model,)
        self.lift_features = LiftFeatures()
        self.bev_splat = SplatFrames(model)
        self.temporal_fusion = TemporalFusion(model.cfg.lift.discount)
        self.ego_pose = EgoPoseChannels()

    def forward(
        self, image: Tensor, intrinsics: Tensor, extrinsics: Tensor, future_egomotion: Tensor
    ) -> dict[str, Tensor]:
        return self.perceive_predict(image, intrinsics, extrinsics, future_egomotion)

    def perceive_predict(
        self, image: Tensor, intrinsics: Tensor, extrinsics: Tensor, future_egomotion: Tensor
    ) -> dict[str, Tensor]:
        """SAD.forward: encoder, lift-splat, distribution, dual pathway, SEW trunk, decoder."""
        reset_neurons(self._model[0])
        cfg = self.cfg
        s = cfg.time_receptive_field
        image, intrinsics = image[:, :s].contiguous(), intrinsics[:, :s].contiguous()
        extrinsics, egomotion = extrinsics[:, :s].contiguous(), future_egomotion[:, :s].contiguous()
        b, s, n = image.shape[:3]
        features, depth = self.encoder(image.reshape(b * s * n, *image.shape[3:]))
        lifted = self.lift_features(features, depth)
        bev = self.temporal_fusion(self.bev_splat(lifted, intrinsics, extrinsics, egomotion))
        states = self.ego_pose(bev, egomotion) if cfg.input_egopose else bev
        cam_front = features.view(b, s, n, *features.shape[1:])[:, -1, cfg.image.front_index]
        latent = self.present_distribution.sample(states[:, -1:].contiguous()).sample
        heads = self.decoder(self.future_prediction(latent, states))
        out = {"depth_prediction": depth.view(b, s, n, *depth.shape[1:]), "cam_front": cam_front}
        out.update({k: v for k, v in heads.items() if v is not None})
        return out


class SADTraceRoot(PerceptionTraceRoot):
    """Forward and planning: ``trajs`` are the commanded candidates (B, M, T, 3), points 1..T."""

    def __init__(self, model: SAD) -> None:
        super().__init__(model)
        if not model.cfg.planning.enabled:
            raise TraceError("the model was built without planning; trace without 'trajs'")
        self.trajectory_cost = TrajectoryCost(model)
        prior = model.planning.ego_prior
        self.ego_motion_prior = None if prior is None else EgoMotionPrior(prior)
        self.trajectory_select = TrajectorySelect()

    def forward(  # type: ignore[override]
        self,
        image: Tensor,
        intrinsics: Tensor,
        extrinsics: Tensor,
        future_egomotion: Tensor,
        trajs: Tensor,
        target_point: Tensor,
    ) -> dict[str, Tensor]:
        out = self.perceive_predict(image, intrinsics, extrinsics, future_egomotion)
        out.update(self.plan(out, trajs, target_point, future_egomotion))
        return out

    def plan(
        self,
        out: dict[str, Tensor],
        trajs: Tensor,
        target_point: Tensor,
        future_egomotion: Tensor,
    ) -> dict[str, Tensor]:
        """Planning.plan at inference, as evaluate.py feeds it, on pre-filtered candidates."""
        s = self.cfg.time_receptive_field
        seg, ped = out["segmentation"], out["pedestrian"]
        occupancy = torch.logical_or(seg.argmax(2), ped.argmax(2))[:, s:]
        lane, drivable = split_hd_map(out["hdmap"])
        if lane.shape[1] != 2:
            raise TraceError("tracing planning needs 2-class hd-map heads (hdmap_elements 2)")
        cost = self.trajectory_cost(
            trajs[..., :2],
            out["costvolume"][:, s:],
            occupancy,
            torch.softmax(lane, dim=1)[:, 1],
            torch.softmax(drivable, dim=1)[:, 1],
            target_point,
        )
        if self.ego_motion_prior is not None:  # the model's order: (C_fc + sum_t C_fo) + prior
            past = future_egomotion[:, :s]  # sliced only here: the official graph stays as it was
            cost = cost + self.ego_motion_prior(trajs[..., :2], past)
        selected, index = self.trajectory_select(trajs, cost)
        h0 = self.planning.initial_state(out["cam_front"])
        final = self.planning.refine(selected, h0, target_point)
        return {
            "plan_cost": cost,
            "selected_index": index,
            "selected_traj": selected,
            "final_traj": final,
        }
