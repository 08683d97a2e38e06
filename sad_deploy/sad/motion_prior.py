"""Ego-motion prior of the planner's selection (a deviation from the official head, opt-in).

The official SAD sees the ego speed only through the 6 broadcast ego-motion channels of the BEV
state, so a cost volume that has not learned to read them selects candidates of the wrong speed.
This prior adds, to every candidate's cost, its distance to the extrapolated past ego motion:

    step      = inverse(pose_vec2mat(egomotion[:, S-2]))      the last past step, frame S-2 -> S-1
    cv:   p_k = (k |s|, 0)                                    straight ahead at the last speed
    ctrv: p_k = sum_{j<k} R(j phi) s                          the last step repeated (yaw rate phi)
    prior[m]  = weight * sum_{k=1..T} || tau_m[k] - p_k ||_2  (metres, per point like progress)

with s the step's planar translation and phi its yaw, in (x forward, y left), turned into the
planner's axes (x lateral right, y forward). ``egomotion[:, S-1]`` is the step into the first
*future* frame and is never read. The motion is planar: pitch, roll and z are ignored, as the
plan is a BEV plan (the synthetic scenes are planar, so CTRV equals evaluate's ``ctrv``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

from sad_deploy.errors import DataError

PriorMode = Literal["cv", "ctrv"]
PRIOR_MODES: tuple[str, ...] = ("cv", "ctrv")


def _last_step(egomotion: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, S, 6) past ego motion -> the last past step's planar translation (B, 2) and yaw (B,).

    egomotion[:, S-2] = (t, r) of inverse(pose_{S-1}) @ pose_{S-2} = [Rz(r_z), t]; its inverse,
    the step itself, is [Rz(-r_z), -Rz(-r_z) t].
    """
    if egomotion.ndim != 3 or egomotion.shape[-1] != 6 or egomotion.shape[1] < 2:
        raise DataError(
            f"the ego-motion prior needs past ego motion (B, S >= 2, 6), got "
            f"{tuple(egomotion.shape)}; pass future_egomotion[:, :receptive_field]"
        )
    last = egomotion[:, -2]
    phi = -last[:, 5]
    cos, sin = phi.cos(), phi.sin()
    tx, ty = last[:, 0], last[:, 1]
    step = torch.stack([-(cos * tx - sin * ty), -(sin * tx + cos * ty)], dim=-1)
    return step, phi


def extrapolate(egomotion: torch.Tensor, n_future: int, mode: PriorMode) -> torch.Tensor:
    """(B, S, 6) past ego motion -> (B, T, 2) extrapolated points in (x right, y forward)."""
    step, phi = _last_step(egomotion)
    k = torch.arange(n_future, dtype=step.dtype, device=step.device)
    if mode == "cv":
        # k + 1 metres-per-step multiples, straight along the present heading.
        forward = (k + 1.0)[None, :] * step.norm(dim=-1)[:, None]
        left = torch.zeros_like(forward)
    elif mode == "ctrv":
        angle = k[None, :] * phi[:, None]  # the heading of step j is j * phi
        cos, sin = angle.cos(), angle.sin()
        sx, sy = step[:, None, 0], step[:, None, 1]
        forward = (cos * sx - sin * sy).cumsum(dim=1)
        left = (sin * sx + cos * sy).cumsum(dim=1)
    else:
        raise DataError(f"unknown ego-motion prior mode {mode!r}; use one of {PRIOR_MODES}")
    return torch.stack([-left, forward], dim=-1)


def prior_cost(
    trajs: torch.Tensor, egomotion: torch.Tensor, weight: float, mode: PriorMode
) -> torch.Tensor:
    """weight * sum_t ||tau[m, t] - p_t||: (B, M, T, 2) candidates, (B, S, 6) -> (B, M)."""
    if trajs.ndim != 4 or trajs.shape[-1] != 2 or trajs.shape[0] != egomotion.shape[0]:
        raise DataError(
            f"the ego-motion prior needs candidates (B, M, T, 2) for a batch of "
            f"{egomotion.shape[0]}, got {tuple(trajs.shape)}"
        )
    points = extrapolate(egomotion, trajs.shape[2], mode).to(trajs.dtype)
    distance = (trajs - points[:, None]).square().sum(dim=-1).sqrt()
    return distance.sum(dim=-1) * weight


@dataclass(frozen=True)
class EgoPrior:
    """The planner's ego-motion prior term: ``weight`` and the extrapolation ``mode``."""

    weight: float
    mode: PriorMode = "ctrv"

    def __call__(self, trajs: torch.Tensor, egomotion: torch.Tensor) -> torch.Tensor:
        """(B, M, T, 2) candidates, (B, S, 6) past ego motion -> (B, M) prior cost."""
        return prior_cost(trajs, egomotion, self.weight, self.mode)
