"""SAD model configuration as data: validated, frozen, loadable from YAML.

`SADConfig.load("official" | "tiny" | path)` reads `models/<name>/config.yaml` (or any YAML file);
`SADConfig.from_official_yaml(path)` reads a yacs config of the official repository.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from sad_deploy.errors import ConfigError

Bound = tuple[float, float, float]
CAMERAS = (
    "CAM_FRONT_LEFT",
    "CAM_FRONT",
    "CAM_FRONT_RIGHT",
    "CAM_BACK_LEFT",
    "CAM_BACK",
    "CAM_BACK_RIGHT",
)


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class ImageConfig(_Frozen):
    """Camera images as the model receives them."""

    final_dim: tuple[int, int] = Field((224, 480), description="(H, W) after resize and crop")
    resize_scale: float = Field(0.3, gt=0)
    top_crop: int = Field(46, ge=0)
    names: tuple[str, ...] = Field(CAMERAS, min_length=1)
    front_index: int = Field(1, ge=0, description="index of CAM_FRONT; its feature feeds planning")


class LiftConfig(_Frozen):
    """BEV grid (x forward, y left, z up, metres) and depth bins for lift-splat."""

    x_bound: Bound = (-50.0, 50.0, 0.5)
    y_bound: Bound = (-50.0, 50.0, 0.5)
    z_bound: Bound = (-10.0, 10.0, 20.0)
    d_bound: Bound = (2.0, 50.0, 1.0)
    discount: float = Field(0.5, ge=0, le=1, description="leaky BEV fusion factor over past frames")


class EncoderConfig(_Frozen):
    """Spiking conv stem and its DeepLab / merge heads."""

    downsample: int = Field(8, description="feature stride; the stem is built for 8")
    out_channels: int = Field(64, gt=0)
    repeat_t: int = Field(4, gt=0, description="sequence repetition of the analog image")
    stem_dims: tuple[int, int, int, int] = (48, 96, 192, 384)
    mlp_ratio: int = Field(4, gt=0)
    head_hidden: int = Field(64, gt=0)
    aspp_rates: tuple[int, int, int] = (12, 24, 36)


class DistributionConfig(_Frozen):
    """Present Gaussian distribution head."""

    latent_dim: int = Field(32, gt=0)
    min_log_sigma: float = -5.0
    max_log_sigma: float = 5.0


class FutureConfig(_Frozen):
    """Dual-pathway mixer and SEW prediction trunk."""

    hidden: int = Field(384, gt=0, description="width inside the trunk's layer2/layer3 blocks")
    mixture: bool = True


class DecoderConfig(_Frozen):
    """Membrane-shortcut U-Net decoder."""

    widths: tuple[int, int, int] = (64, 128, 256)
    vehicle_classes: int = Field(2, gt=1)
    hdmap_elements: int = Field(2, gt=0)


class CostConfig(_Frozen):
    """ST-P3 cost-function weights."""

    safety: float = 1.0
    lambda_: float = Field(1.0, alias="lambda")
    headway: float = 1.0
    lrdivider: float = 10.0
    comfort: float = 0.1
    progress: float = 0.5
    volume: float = 100.0
    rule: float = 5.0

    model_config = ConfigDict(frozen=True, extra="forbid", populate_by_name=True)


class PlanningConfig(_Frozen):
    """Trajectory scoring and spiking-GRU refinement."""

    enabled: bool = True
    sample_num: int = Field(1800, gt=0)
    gru_state_size: int = Field(256, gt=0)
    commands: tuple[str, ...] = ("LEFT", "FORWARD", "RIGHT")
    cost: CostConfig = CostConfig()
    ego_length: float = Field(4.084, gt=0)
    ego_width: float = Field(1.85, gt=0)
    # Deviations from the official head, off by default (models/tiny/MODEL_CARD.md says why).
    residual_refine: bool = Field(
        False, description="final point i = selected point i + decoder(h_i) (last Linear zeroed)"
    )
    ego_prior_weight: float = Field(
        0.0, ge=0, description="selection cost += w * sum_t |tau_t - p_t| (m); 0 = official"
    )
    ego_prior: Literal["cv", "ctrv"] = Field(
        "ctrv", description="p_t: constant velocity or constant turn rate of the last past step"
    )


class SADConfig(_Frozen):
    """Every hyper-parameter that shapes the SAD network."""

    name: str = "official"
    time_receptive_field: int = Field(3, gt=0)
    n_future_frames: int = Field(6, gt=0)
    input_egopose: bool = True
    bn_momentum: float = Field(0.05, gt=0, le=1)
    image: ImageConfig = ImageConfig()
    lift: LiftConfig = LiftConfig()
    encoder: EncoderConfig = EncoderConfig()
    distribution: DistributionConfig = DistributionConfig()
    future: FutureConfig = FutureConfig()
    decoder: DecoderConfig = DecoderConfig()
    planning: PlanningConfig = PlanningConfig()

    @model_validator(mode="after")
    def _check_shapes(self) -> SADConfig:
        h, w = self.image.final_dim
        if self.encoder.downsample != 8:
            raise ValueError("encoder.downsample must be 8 (the stem has three stride-2 stages)")
        if h % 16 or w % 16:
            raise ValueError(f"image.final_dim {h}x{w}: both sides must be multiples of 16")
        bx, by = self.bev_dimension[:2]
        if bx % 8 or by % 8:
            raise ValueError(f"BEV {bx}x{by}: both sides must be multiples of 8 (decoder depth)")
        if self.planning.enabled and self.planning.gru_state_size != self.derived_gru_state_size:
            raise ValueError(
                f"planning.gru_state_size {self.planning.gru_state_size} must equal the reduced "
                f"front-camera feature size {self.derived_gru_state_size} for this image size"
            )
        if self.planning.sample_num % len(self.planning.commands):
            raise ValueError("planning.sample_num must be divisible by the number of commands")
        return self

    @property
    def feature_size(self) -> tuple[int, int]:
        """(H, W) of the encoder's 1/8 feature map."""
        h, w = self.image.final_dim
        return h // 8, w // 8

    @property
    def depth_bins(self) -> int:
        """Number of depth bins of the frustum."""
        lo, hi, step = self.lift.d_bound
        return math.ceil((hi - lo) / step)

    @property
    def bev_dimension(self) -> tuple[int, int, int]:
        """BEV cells along x, y, z."""
        return tuple(  # type: ignore[return-value]
            int((b[1] - b[0]) / b[2])
            for b in (self.lift.x_bound, self.lift.y_bound, self.lift.z_bound)
        )

    @property
    def bev_channels(self) -> int:
        """Channels of a BEV state (features + ego-motion)."""
        return self.encoder.out_channels + (6 if self.input_egopose else 0)

    @property
    def derived_gru_state_size(self) -> int:
        """Planning h0 size: reduce_channel ends at C/8 channels after three stride-2 stages."""
        h, w = self.feature_size
        for _ in range(3):
            h, w = (h + 1) // 2, (w + 1) // 2
        return (self.encoder.out_channels // 8) * h * w

    @classmethod
    def load(cls, name_or_path: str | Path) -> SADConfig:
        """Load a shipped config by name (`official`, `tiny`) or a YAML file."""
        path = _resolve(name_or_path)
        try:
            data = yaml.safe_load(path.read_text())
        except yaml.YAMLError as exc:
            raise ConfigError(f"{path}: not valid YAML: {exc}") from None
        return cls.from_dict(data or {}, source=str(path))

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "<dict>") -> SADConfig:
        """Validate a plain mapping; errors name the field path."""
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            raise ConfigError(_format_validation(source, exc)) from None

    @classmethod
    def from_official_yaml(cls, path: str | Path) -> SADConfig:
        """Read a yacs config of the official SAD repository (keys like IMAGE.FINAL_DIM)."""
        from sad_deploy.sad.official_config import convert_official

        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"{p}: no such official config file")
        return cls.from_dict(convert_official(yaml.safe_load(p.read_text()) or {}), source=str(p))

    def to_yaml(self) -> str:
        """The config as YAML (round-trips through `load`)."""
        return yaml.safe_dump(self.model_dump(mode="json", by_alias=True), sort_keys=False)


def models_dir() -> Path:
    """The shipped `models/` directory (override with SAD_DEPLOY_MODELS)."""
    env = os.environ.get("SAD_DEPLOY_MODELS")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "models"


def _resolve(name_or_path: str | Path) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml"):
        if not p.is_file():
            raise ConfigError(f"{p}: no such config file")
        return p
    candidate = models_dir() / str(name_or_path) / "config.yaml"
    if not candidate.is_file():
        known = sorted(d.name for d in models_dir().glob("*/config.yaml") for d in [d.parent])
        raise ConfigError(f"unknown model config {name_or_path!r}; shipped: {', '.join(known)}")
    return candidate


def _format_validation(source: str, exc: ValidationError) -> str:
    lines = []
    for err in exc.errors():
        loc = ".".join(str(x) for x in err["loc"]) or "<root>"
        lines.append(f"{source}: {loc}: {err['msg']}")
    return "; ".join(lines)
