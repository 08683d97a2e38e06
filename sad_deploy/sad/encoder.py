"""The SAD image encoder: a spiking conv stem with membrane-shortcut blocks and two heads.

Input (T, N, 3, H, W): N = batch x frames x cameras images, each repeated T times (direct
encoding of the analog image). Output: a real feature map and depth logits at 1/8 resolution,
after rate decoding (mean over T) and ANN merge heads. Module names follow the official
``CoinMLP`` / ``Sps_downsampling`` so official checkpoints load.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from sad_deploy.sad.config import EncoderConfig
from sad_deploy.sad.layers import SeqToANN, batch_norm_fresh, can_add_into
from sad_deploy.sad.neurons import MultiStepLIF, reset_neurons


def _conv_bn(cin: int, cout: int, k: int = 3, pad: int = 1) -> nn.Sequential:
    return nn.Sequential(
        SeqToANN(nn.Conv2d(cin, cout, k, padding=pad, bias=True), nn.BatchNorm2d(cout))
    )


def _eager_inference(x: torch.Tensor) -> bool:
    return not torch.is_grad_enabled() and not isinstance(x, torch.fx.Proxy)


class MSConvBlock(nn.Module):
    """Membrane-shortcut block.

    a = x + BN(conv(LIF(x))); out = a + BN(conv(LIF(BN(conv(LIF(a)))))).
    """

    def __init__(self, dim: int, mlp_ratio: int) -> None:
        super().__init__()
        self.neuron1 = MultiStepLIF(detach_reset=True)
        self.conv1 = _conv_bn(dim, dim)
        self.neuron2 = MultiStepLIF(detach_reset=True)
        self.conv2 = _conv_bn(dim, dim * mlp_ratio)
        self.neuron3 = MultiStepLIF(detach_reset=True, inplace=True)
        self.conv3 = _conv_bn(dim * mlp_ratio, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.conv1(self.neuron1(x))
        x = y.add_(x) if can_add_into(y, x) else y + x
        y = self.conv3(self.neuron3(self.conv2(self.neuron2(x))))
        return y.add_(x) if can_add_into(y, x) else y + x


class MSDownSampling(nn.Module):
    """[LIF ->] strided conv -> BN; the first stage sees the analog image, so it has no LIF."""

    def __init__(
        self, cin: int, cout: int, kernel: int, stride: int, pad: int, first: bool
    ) -> None:
        super().__init__()
        self.encode_conv = nn.Conv2d(cin, cout, kernel_size=kernel, stride=stride, padding=pad)
        self.encode_bn = nn.BatchNorm2d(cout)
        if not first:
            self.encode_lif = MultiStepLIF(detach_reset=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        t, b = x.shape[:2]
        if hasattr(self, "encode_lif"):
            x = self.encode_lif(x)
        y = batch_norm_fresh(self.encode_bn, self.encode_conv(x.flatten(0, 1)))
        return y.reshape(t, b, *y.shape[1:]).contiguous()

    def forward_once(self, x: torch.Tensor, repeat: int) -> torch.Tensor:
        """First stage on one copy of the image, repeated over T afterwards (same values)."""
        y = batch_norm_fresh(self.encode_bn, self.encode_conv(x))
        return y.unsqueeze(0).expand(repeat, *y.shape).contiguous()


class SpikingStem(nn.Module):
    """``Sps_downsampling``: 1/2 -> 1/4 -> 1/8 (output_1) and a parallel 1/16 branch (output_2)."""

    def __init__(self, dims: tuple[int, int, int, int], mlp_ratio: int) -> None:
        super().__init__()
        d0, d1, d2, d3 = dims
        self.downsample1_1 = MSDownSampling(3, d0, 7, 2, 3, first=True)
        self.ConvBlock1_1 = nn.ModuleList([MSConvBlock(d0, mlp_ratio)])
        self.downsample1_2 = MSDownSampling(d0, d1, 3, 2, 1, first=False)
        self.ConvBlock1_2 = nn.ModuleList([MSConvBlock(d1, mlp_ratio)])
        self.downsample2 = MSDownSampling(d1, d2, 3, 2, 1, first=False)
        self.ConvBlock2_1 = nn.ModuleList([MSConvBlock(d2, mlp_ratio)])
        self.ConvBlock2_2 = nn.ModuleList([MSConvBlock(d2, mlp_ratio)])
        self.downsample3 = MSDownSampling(d2, d3, 3, 2, 1, first=False)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.downsample1_1(x)
        return self.forward_after_first(x)

    def forward_after_first(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Everything after the first (analog-input) downsampling."""
        return self.forward_after_stage1(self.ConvBlock1_1[0](x))

    def first_stage(self, images: torch.Tensor, repeat: int, chunk: int | None) -> torch.Tensor:
        """downsample1_1 once per image, repeated over T, then ConvBlock1_1: (T, N, d0, h, w).

        Every op of this stage works image by image in eval (convs per image, BN with running
        statistics and LIF per element along T), so eager inference runs it ``chunk`` images at
        a time and the 4x-wide hidden layer (1.5 GB for the official 72 image copies, plus
        oneDNN's blocked copies of it) never exists whole. oneDNN's convs give every image the
        same bits at any batch size at the official, reference-bundle and tiny shapes
        (``bench/forward.py --check``, tests/test_sad_official.py, tests/test_sad_inference.py);
        ``chunk=None`` is the one-batch arithmetic for shapes nobody has checked.
        """
        block = self.ConvBlock1_1[0]
        n = images.shape[0]
        if chunk is None or chunk >= n or self.training or not _eager_inference(images):
            return block(self.downsample1_1.forward_once(images, repeat))
        out: torch.Tensor | None = None
        for start in range(0, n, chunk):
            reset_neurons(block)  # each chunk starts from V = 0, as the whole batch would
            part = block(self.downsample1_1.forward_once(images[start : start + chunk], repeat))
            if out is None:
                out = part.new_empty(part.shape[0], n, *part.shape[2:])
            out[:, start : start + chunk] = part
        assert out is not None
        return out

    def forward_after_stage1(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Everything after the first stage (downsample1_1 and ConvBlock1_1)."""
        x = self.ConvBlock1_2[0](self.downsample1_2(x))
        x = self.ConvBlock2_1[0](self.downsample2(x))
        return self.ConvBlock2_2[0](x), self.downsample3(x)


def _lif_atan() -> MultiStepLIF:
    # Always fed a fresh BN output, so inference may overwrite it.
    return MultiStepLIF(surrogate="atan", detach_reset=True, inplace=True)


def _conv_bn_lif(cin: int, cout: int, k: int, pad: int = 0, dil: int = 1) -> list[nn.Module]:
    conv = nn.Conv2d(cin, cout, k, padding=pad, dilation=dil, bias=False)
    return [SeqToANN(conv), SeqToANN(nn.BatchNorm2d(cout)), _lif_atan()]


class SpikingASPPPooling(nn.Sequential):
    """Global-average-pool branch, broadcast back to the input size by bilinear upsampling."""

    def __init__(self, cin: int, cout: int) -> None:
        super().__init__(SeqToANN(nn.AdaptiveAvgPool2d(1)), *_conv_bn_lif(cin, cout, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        t, n = x.shape[:2]
        size = x.shape[-2:]
        y = super().forward(x).flatten(0, 1)
        y = F.interpolate(y, size=size, mode="bilinear", align_corners=False)
        return y.reshape(t, n, *y.shape[1:])


class SpikingASPP(nn.Module):
    """Atrous spatial pyramid pooling with a LIF after every branch and after the projection."""

    def __init__(self, cin: int, rates: tuple[int, ...], cout: int) -> None:
        super().__init__()
        branches: list[nn.Module] = [nn.Sequential(*_conv_bn_lif(cin, cout, 1))]
        branches += [nn.Sequential(*_conv_bn_lif(cin, cout, 3, r, r)) for r in rates]
        branches.append(SpikingASPPPooling(cin, cout))
        self.convs = nn.ModuleList(branches)
        project = _conv_bn_lif(len(branches) * cout, cout, 1)
        self.project = nn.Sequential(*project, nn.Dropout(0.5))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.project(torch.cat([branch(x) for branch in self.convs], dim=2))


class SpikingDeepLabHead(nn.Sequential):
    """ASPP -> conv3x3 -> BN -> LIF -> conv1x1 (bias); the output is real."""

    def __init__(self, cin: int, cout: int, hidden: int, rates: tuple[int, ...]) -> None:
        super().__init__(
            SpikingASPP(cin, rates, hidden),
            SeqToANN(nn.Conv2d(hidden, hidden, 3, padding=1, bias=False)),
            SeqToANN(nn.BatchNorm2d(hidden)),
            _lif_atan(),
            SeqToANN(nn.Conv2d(hidden, cout, 1)),
        )


class MergeUpsamplingConcat(nn.Module):
    """ANN merge: upsample x2, concat with the 1/8 rate map, conv-BN-conv-BN (no nonlinearity)."""

    def __init__(self, cin: int, cout: int) -> None:
        super().__init__()
        self.upsample = nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False)
        self.conv = nn.Sequential(
            nn.Conv2d(cin, cout, 3, padding=1, bias=False),
            nn.BatchNorm2d(cout),
            nn.Conv2d(cout, cout, 3, padding=1, bias=False),
            nn.BatchNorm2d(cout),
        )

    def forward(self, x_to_upsample: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        return self.conv(torch.cat([x, self.upsample(x_to_upsample)], dim=1))


class Encoder(nn.Module):
    """``CoinMLP``: stem, head LIFs, rate decoding, DeepLab heads and merge heads."""

    def __init__(self, cfg: EncoderConfig, depth_bins: int) -> None:
        super().__init__()
        _, _, d2, d3 = cfg.stem_dims
        rates = tuple(cfg.aspp_rates)
        self.repeat_t = cfg.repeat_t
        # Images per pass through the first stage in eager inference (None: all at once); it
        # bounds peak memory and leaves every value unchanged (SpikingStem.first_stage).
        self.first_stage_chunk: int | None = 2
        self.depth_layer_1 = SpikingDeepLabHead(d3, d3, cfg.head_hidden, rates)
        self.depth_layer_2 = MergeUpsamplingConcat(d2 + d3, depth_bins)
        self.feature_layer_1 = SpikingDeepLabHead(d3, d3, cfg.head_hidden, rates)
        self.feature_layer_2 = MergeUpsamplingConcat(d2 + d3, cfg.out_channels)
        self.patch_embed = SpikingStem(cfg.stem_dims, cfg.mlp_ratio)
        self.head_lif = MultiStepLIF(detach_reset=True, inplace=True)
        self.head_lif_2 = MultiStepLIF(detach_reset=True, inplace=True)

    def forward(
        self, images: torch.Tensor, chunk: int | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, 3, H, W) analog images -> (features (N, C, h, w), depth logits (N, D, h, w)).

        The first conv sees T identical copies of each image, so it runs once and is repeated.
        ``chunk`` bounds memory by encoding that many images at a time; images are independent,
        so only peak memory changes.
        """
        if chunk is None or chunk >= images.shape[0]:
            return self._encode(images)
        parts = []
        for start in range(0, images.shape[0], chunk):
            reset_neurons(self)
            parts.append(self._encode(images[start : start + chunk]))
        return torch.cat([p[0] for p in parts]), torch.cat([p[1] for p in parts])

    def _encode(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        stem = self.patch_embed
        x = stem.first_stage(images, self.repeat_t, self.first_stage_chunk)
        return self.forward_heads(*stem.forward_after_stage1(x))

    def forward_seq(self, x_seq: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The official call: a (T, N, 3, H, W) sequence through every stage."""
        return self.forward_heads(*self.patch_embed(x_seq))

    def forward_heads(
        self, out1: torch.Tensor, out2: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Head LIFs, rate decoding and the feature / depth heads."""
        x1 = self.head_lif(out1).mean(dim=0)
        s2 = self.head_lif_2(out2)
        feature = self.feature_layer_2(self.feature_layer_1(s2).mean(dim=0), x1)
        depth = self.depth_layer_2(self.depth_layer_1(s2).mean(dim=0), x1)
        return feature, depth
