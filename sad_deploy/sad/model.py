"""The SAD network: perception (encoder + lift-splat), prediction, decoder and planning.

``SAD.forward(image, intrinsics, extrinsics, future_egomotion)`` and ``SAD.planning(...)`` take
the arguments and return the keys of the official ``SAD``, so the official evaluation loop runs
against this model unchanged. Unlike the official code, any batch size works (frame axes are
permuted, not reshaped, into the LIF time axis) and neuron state is cleared at every forward.
"""

from __future__ import annotations

import torch
from torch import nn

from sad_deploy.sad.config import SADConfig
from sad_deploy.sad.cost import CostWeights
from sad_deploy.sad.decoder import Decoder
from sad_deploy.sad.distribution import DistributionModule
from sad_deploy.sad.encoder import Encoder
from sad_deploy.sad.future import FuturePrediction
from sad_deploy.sad.geometry import bev_parameters
from sad_deploy.sad.liftsplat import (
    egomotion_channels,
    frustum_to_ego,
    lift_features,
    make_frustum,
    splat_sequence,
)
from sad_deploy.sad.motion_prior import EgoPrior
from sad_deploy.sad.neurons import reset_neurons
from sad_deploy.sad.planning import Planning


def _frozen(t: torch.Tensor) -> nn.Parameter:
    return nn.Parameter(t, requires_grad=False)


class SAD(nn.Module):
    """Spiking Autonomous Driving (Zhu et al., NeurIPS 2024), official module tree and names."""

    def __init__(self, cfg: SADConfig) -> None:
        super().__init__()
        self.cfg = cfg
        resolution, start, dimension = bev_parameters(cfg.lift)
        self.bev_resolution = _frozen(resolution)
        self.bev_start_position = _frozen(start)
        self.bev_dimension = _frozen(dimension)
        self.frustum = _frozen(make_frustum(cfg.image.final_dim, cfg.lift.d_bound))
        self.receptive_field = cfg.time_receptive_field
        # Images encoded per call in eval; None = all at once, the official arithmetic. A chunk
        # lowers peak memory but changes conv batch sizes, which can change the last bits.
        self.encoder_chunk: int | None = None
        self.n_future = cfg.n_future_frames
        self.latent_dim = cfg.distribution.latent_dim
        channels = cfg.bev_channels
        self.encoder = Encoder(cfg.encoder, cfg.depth_bins)
        d = cfg.distribution
        self.present_distribution = DistributionModule(
            channels, d.latent_dim, d.min_log_sigma, d.max_log_sigma
        )
        self.future_prediction = FuturePrediction(
            channels, d.latent_dim, cfg.future.hidden, cfg.n_future_frames, cfg.future.mixture
        )
        self.decoder = Decoder(
            channels, cfg.decoder, cfg.time_receptive_field, cfg.planning.enabled
        )
        if cfg.planning.enabled:
            self.planning = _build_planning(cfg)
        for m in self.modules():
            if isinstance(m, nn.modules.batchnorm._BatchNorm):
                m.momentum = cfg.bn_momentum

    def forward(
        self,
        image: torch.Tensor,
        intrinsics: torch.Tensor,
        extrinsics: torch.Tensor,
        future_egomotion: torch.Tensor,
    ) -> dict[str, torch.Tensor | None]:
        """Perception and prediction: the official output dict (depth, cam_front, BEV heads)."""
        reset_neurons(self)
        s = self.receptive_field
        image, intrinsics = image[:, :s].contiguous(), intrinsics[:, :s].contiguous()
        extrinsics, egomotion = extrinsics[:, :s].contiguous(), future_egomotion[:, :s].contiguous()
        bev, depth, cam_front = self.perceive(image, intrinsics, extrinsics, egomotion)
        states = self.add_egomotion(bev, egomotion)
        latent = self.present_distribution.sample(states[:, -1:].contiguous()).sample
        future = self.future_prediction(latent, states)
        return {"depth_prediction": depth, "cam_front": cam_front, **self.decoder(future)}

    def perceive(
        self,
        image: torch.Tensor,
        intrinsics: torch.Tensor,
        extrinsics: torch.Tensor,
        egomotion: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Images -> (fused BEV (B, S, C, X, Y), depth logits (B, S, N, D, h, w), cam_front)."""
        b, s, n = image.shape[:3]
        chunk = None if self.training else self.encoder_chunk
        features, depth = self.encoder(image.reshape(b * s * n, *image.shape[3:]), chunk=chunk)
        geometry = frustum_to_ego(
            self.frustum, intrinsics.view(b * s, n, 3, 3), extrinsics.view(b * s, n, 4, 4)
        )
        lifted = lift_features(features, depth)
        per_frame = features.view(b, s, n, *features.shape[1:])
        cam_front = per_frame[:, -1, self.cfg.image.front_index]
        bev = splat_sequence(
            lifted.reshape(b, s, n, *lifted.shape[1:]),
            geometry.view(b, s, *geometry.shape[1:]),
            egomotion,
            (self.bev_resolution, self.bev_start_position, self.bev_dimension),
            self.cfg.lift.discount,
        )
        return bev, depth.view(b, s, n, *depth.shape[1:]), cam_front

    def add_egomotion(self, bev: torch.Tensor, egomotion: torch.Tensor) -> torch.Tensor:
        """Append the 6 ego-motion channels (zero for the first frame)."""
        if not self.cfg.input_egopose:
            return bev
        return torch.cat(
            [bev, egomotion_channels(egomotion, (bev.shape[-2], bev.shape[-1]))], dim=-3
        )


def _build_planning(cfg: SADConfig) -> Planning:
    p, c = cfg.planning, cfg.planning.cost
    weights = CostWeights(
        safety=c.safety,
        lambda_=c.lambda_,
        headway=c.headway,
        lrdivider=c.lrdivider,
        comfort=c.comfort,
        progress=c.progress,
        volume=c.volume,
        rule=c.rule,
    )
    return Planning(
        feature_channels=cfg.encoder.out_channels,
        gru_input_size=6,
        gru_state_size=p.gru_state_size,
        x_bound=cfg.lift.x_bound,
        y_bound=cfg.lift.y_bound,
        weights=weights,
        ego_length=p.ego_length,
        ego_width=p.ego_width,
        sample_num=p.sample_num,
        commands=p.commands,
        residual=p.residual_refine,
        ego_prior=EgoPrior(p.ego_prior_weight, p.ego_prior) if p.ego_prior_weight > 0 else None,
    )


def build_model(config: SADConfig | str) -> SAD:
    """Build SAD from a config (or a config name / YAML path), in eval mode."""
    cfg = config if isinstance(config, SADConfig) else SADConfig.load(config)
    return SAD(cfg).eval()
