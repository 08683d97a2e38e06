"""Future prediction: the dual-pathway LIF mixer and the SEW-ResNet trunk over 9 frames."""

from __future__ import annotations

import torch
from torch import nn

from sad_deploy.sad.layers import (
    batch_norm_fresh,
    batch_to_seq,
    can_add_into,
    conv3x3,
    seq_to_batch,
)
from sad_deploy.sad.neurons import LIF, MultiStepLIF


def _conv_bn(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(conv3x3(cin, cout, bias=True), nn.BatchNorm2d(cout))


class DualLIFMixer(nn.Module):
    """``Dual_LIF_temporal_mixer``: two single-step LIF pathways whose spikes are ANDed.

    Pathway 1 integrates the latent sample z, pathway 2 the BEV state. Both membranes are
    initialised to softmax(present BEV, dim=2) after LIF2's warm-up over the past frames (the
    warm-up membrane is overwritten, as in the official code).
    """

    def __init__(self, latent_dim: int, channels: int, n_future: int, mixture: bool) -> None:
        super().__init__()
        self.n_future = n_future
        self.mixture = mixture
        self.lif1 = LIF(surrogate="atan")
        self.lif2 = LIF(surrogate="atan")
        self.conv_update_1 = _conv_bn(latent_dim + channels, channels)
        self.conv_update_2 = _conv_bn(2 * channels, channels)
        self.conv_decoder_lif = nn.Sequential(
            conv3x3(channels, channels, bias=True), nn.BatchNorm2d(channels), LIF(surrogate="atan")
        )

    def _cell1(self, x: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        return self.lif1(self.conv_update_1(torch.cat([x, state], dim=1)))

    def _cell2(self, x: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        return self.lif2(self.conv_update_2(torch.cat([x, state], dim=1)))

    def forward(self, z: torch.Tensor, states: torch.Tensor) -> torch.Tensor:
        """z (B, 1, L, H, W), states (B, S, C, H, W) -> future spikes (B, F, C, H, W)."""
        h = states[:, 0]
        for t in range(states.shape[1] - 1):
            h = self._cell2(states[:, t], h)
        r1 = r2 = states[:, -1]
        self.lif1.v = torch.softmax(r1, dim=2)
        self.lif2.v = torch.softmax(r2, dim=2)
        latent = z[:, 0]
        future = []
        for _ in range(self.n_future):
            r1 = self._cell1(latent, r1)
            h = self._cell2(r2, h)
            r2 = self.conv_decoder_lif(h)
            cur = r2 * r1
            future.append(cur)
            if self.mixture:
                r1 = r2 = cur
        return torch.stack(future, dim=1)


class SEWBlock(nn.Module):
    """Spike-element-wise ADD block over time: out = x + LIF(BN(conv(LIF(BN(conv(x))))))."""

    def __init__(self, channels: int, hidden: int) -> None:
        super().__init__()
        self.conv1 = conv3x3(channels, hidden)
        self.bn1 = nn.BatchNorm2d(hidden)
        self.sn1 = MultiStepLIF(detach_reset=False, inplace=True)
        self.conv2 = conv3x3(hidden, channels)
        self.bn2 = nn.BatchNorm2d(channels)
        self.sn2 = MultiStepLIF(detach_reset=False, inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        t, b = x.shape[:2]
        y = batch_norm_fresh(self.bn1, self.conv1(x.flatten(0, 1)))
        y = self.sn1(y.view(t, b, *y.shape[1:]))
        y = batch_norm_fresh(self.bn2, self.conv2(y.flatten(0, 1)))
        y = self.sn2(y.view(t, b, *y.shape[1:]))
        return y.add_(x) if can_add_into(y, x) else x + y


class FuturePrediction(nn.Module):
    """Dual-pathway rollout of F future frames, then the SEW trunk over all S + F frames."""

    def __init__(
        self, channels: int, latent_dim: int, hidden: int, n_future: int, mixture: bool
    ) -> None:
        super().__init__()
        self.layer1 = nn.Sequential(SEWBlock(channels, channels), SEWBlock(channels, channels))
        self.layer2 = nn.Sequential(SEWBlock(channels, hidden), SEWBlock(channels, hidden))
        self.layer3 = nn.Sequential(SEWBlock(channels, hidden), SEWBlock(channels, hidden))
        self.dual_lif = DualLIFMixer(latent_dim, channels, n_future, mixture)

    def trunk(self, frames: torch.Tensor) -> torch.Tensor:
        """(B, S+F, C, H, W) -> same shape; the frame axis is the LIF time axis."""
        x = seq_to_batch(frames)
        return batch_to_seq(self.layer3(self.layer2(self.layer1(x))))

    def forward(self, z: torch.Tensor, states: torch.Tensor) -> torch.Tensor:
        future = self.dual_lif(z, states)
        return self.trunk(torch.cat([states, future], dim=1))
