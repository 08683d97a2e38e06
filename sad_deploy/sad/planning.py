"""SAD planning: score sampled trajectories with the ST-P3 cost, refine the best with a spiking GRU.

    candidates = the commanded third of the N samples (the official code tiles it x3 back to N)
    k          = argmin_n  C_fc[n] + sum_t C_fo[n, t]                (torch.topk, k = 1)
    h_0        = flatten(reduce_channel(cam_front))                  (4 SpikingBottlenecks)
    x_0        = 0;  for i in 0..T-1:
        h_{i+1} = SGRU([x_i; tau_k[i, :2]; target], h_i),   x_{i+1} = W_2 (W_1 h_{i+1} + b_1) + b_2
    final_traj = [x_1 .. x_T] with a zero heading column

Two opt-in deviations (``PlanningConfig``; both off in the official config):

* ``residual``: x_{i+1} = tau_k[i, :2] + W_2 (W_1 h_{i+1} + b_1) + b_2, with W_2, b_2 zeroed at
  construction, so an untrained head returns the selected candidate (the SGRU learns a
  correction instead of re-deriving absolute positions from a motion-blind camera feature).
* ``ego_prior`` (``motion_prior.EgoPrior``): the selection adds w * sum_t |tau_t - p_t| to
  C_fc + sum_t C_fo, p the extrapolated past ego motion; it needs ``egomotion`` (B, S, 6), the
  model's ``future_egomotion[:, :S]``. The max-margin loss keeps the official learned cost only.

SGRU (spikingjelly SpikingGRUCell, S = Heaviside 1[u >= 0] with ATan surrogate):
    r = S(W_ir x + b_ir + W_hr h + b_hr),  z = S(W_iz x + b_iz + W_hz h + b_hz)
    n = S(W_in x + b_in + r * (W_hn h + b_hn)),   h' = (1 - z) * n + z * h

The cost is evaluated once per distinct candidate (not on the three copies) and tiled back to N,
so cost_fc / cost_fo / the argmin are the official ones. Linear and conv calls run one sample at
a time in eval mode, so a batch gives exactly the B = 1 results (see run_per_sample).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from sad_deploy.errors import ConfigError, DataError
from sad_deploy.sad.bev_grid import BevGrid, EgoBox
from sad_deploy.sad.bottleneck import SpikingBottleneck, run_per_sample
from sad_deploy.sad.cost import CostFunction, CostWeights
from sad_deploy.sad.motion_prior import EgoPrior
from sad_deploy.sad.neurons import Heaviside

Bound = tuple[float, float, float]


class SpikingGRUCell(nn.Module):
    """Single-step spiking GRU cell (spikingjelly 0.0.0.0.12 clock_driven semantics)."""

    def __init__(self, input_size: int, hidden_size: int, bias: bool = True) -> None:
        super().__init__()
        self.hidden_size = hidden_size
        self.linear_ih = nn.Linear(input_size, 3 * hidden_size, bias=bias)
        self.linear_hh = nn.Linear(hidden_size, 3 * hidden_size, bias=bias)
        self.surrogate_function1 = Heaviside("atan")
        self.surrogate_function2 = Heaviside("atan")

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        y_ih = torch.split(self.linear_ih(x), self.hidden_size, dim=1)
        y_hh = torch.split(self.linear_hh(h), self.hidden_size, dim=1)
        r = self.surrogate_function1(y_ih[0] + y_hh[0])
        z = self.surrogate_function1(y_ih[1] + y_hh[1])
        n = self.surrogate_function2(y_ih[2] + r * y_hh[2])
        out: torch.Tensor = (1.0 - z) * n + z * h
        return out


@dataclass(frozen=True)
class PlanResult:
    """Planning intermediates; N counts the tiled candidates (the official cost tensor)."""

    cost_fc: torch.Tensor  # (B, N)
    cost_fo: torch.Tensor  # (B, N, T)
    selected_index: torch.Tensor  # (B,) int64, index into the input trajs (all N samples)
    selected_traj: torch.Tensor  # (B, T, 3)
    h0: torch.Tensor  # (B, gru_state_size)
    final_traj: torch.Tensor  # (B, T, 3)
    cost_prior: torch.Tensor | None = None  # (B, N) ego-motion prior, tiled; None when off


@dataclass(frozen=True)
class CandidateSet:
    """One sample's distinct candidates trajs[start:start + count], tiled ``repeats`` x to N.

    The i-th command picks the i-th block of N / len(commands) samples (LEFT, FORWARD, RIGHT:
    the sampler sorts by final lateral offset); an unknown command scores all N (repeats 1).
    """

    start: int
    count: int
    repeats: int


def split_hd_map(hd_map: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, 2 or 4, H, W) map -> (lane divider, drivable area) channel groups."""
    if hd_map.ndim != 4 or hd_map.shape[1] not in (2, 4):
        raise DataError(
            f"planning hd_map must be (B, 2 or 4, H, W) [lane divider, drivable area], got "
            f"{tuple(hd_map.shape)}"
        )
    half = hd_map.shape[1] // 2
    return hd_map[:, :half], hd_map[:, half:]


class Planning(nn.Module):
    """The official ``planning`` head: cost, selection, SGRU refinement (and the training loss)."""

    def __init__(
        self,
        feature_channels: int,
        gru_input_size: int,
        gru_state_size: int,
        x_bound: Bound,
        y_bound: Bound,
        weights: CostWeights,
        ego_length: float,
        ego_width: float,
        sample_num: int,
        commands: tuple[str, ...],
        residual: bool = False,
        ego_prior: EgoPrior | None = None,
    ) -> None:
        super().__init__()
        if sample_num % len(commands) != 0:
            raise ConfigError(
                f"Planning sample_num {sample_num} must split evenly into the "
                f"{len(commands)} commands {commands}"
            )
        grid = BevGrid(x_bound, y_bound)
        self.cost_function = CostFunction(grid, EgoBox(length=ego_length, width=ego_width), weights)
        self.sample_num = sample_num
        self.commands = commands
        self.num = sample_num // len(commands)
        c = feature_channels
        self.reduce_channel = nn.Sequential(
            SpikingBottleneck(c, c, downsample=True),
            SpikingBottleneck(c, c // 2, downsample=True),
            SpikingBottleneck(c // 2, c // 2, downsample=True),
            SpikingBottleneck(c // 2, c // 8),
        )
        self.GRU = SpikingGRUCell(gru_input_size, gru_state_size)
        self.decoder = nn.Sequential(
            nn.Linear(gru_state_size, gru_state_size), nn.Linear(gru_state_size, 2)
        )
        self.residual = residual
        self.ego_prior = ego_prior
        if residual:
            self.zero_residual()

    def zero_residual(self) -> None:
        """Zero the decoder's last Linear: a residual head then returns the selected candidate."""
        last = self.decoder[-1]
        assert isinstance(last, nn.Linear)
        nn.init.zeros_(last.weight)
        nn.init.zeros_(last.bias)

    def _candidates(self, command: str, n_trajs: int) -> CandidateSet:
        if n_trajs != self.sample_num:
            raise DataError(
                f"planning got {n_trajs} sampled trajectories, the model was built for "
                f"{self.sample_num}; sample PLANNING.SAMPLE_NUM trajectories per scene"
            )
        if command not in self.commands:  # official fallback: score every sample
            return CandidateSet(0, n_trajs, 1)
        return CandidateSet(self.commands.index(command) * self.num, self.num, len(self.commands))

    def initial_state(self, cam_front: torch.Tensor) -> torch.Tensor:
        """h0 = reduce_channel(cam_front).flatten(1)."""
        return run_per_sample(self.reduce_channel, cam_front, batched=self.training).flatten(1)

    def refine(
        self, selected: torch.Tensor, h0: torch.Tensor, target_points: torch.Tensor
    ) -> torch.Tensor:
        """SGRU roll-out over the selected trajectory -> (B, T, 3) with a zero third column."""
        target = target_points.to(dtype=h0.dtype)
        rows = [
            self._refine_one(selected[i : i + 1], h0[i : i + 1], target[i : i + 1])
            for i in range(h0.shape[0])
        ]
        out = torch.cat(rows)
        return torch.cat([out, torch.zeros((*out.shape[:-1], 1), device=out.device)], dim=-1)

    def _refine_one(
        self, selected: torch.Tensor, h: torch.Tensor, target: torch.Tensor
    ) -> torch.Tensor:
        x = torch.zeros((h.shape[0], 2), device=h.device)
        steps = []
        for i in range(selected.shape[1]):
            point = selected[:, i, :2]
            x = torch.cat([x, point, target], dim=-1)
            h = self.GRU(x, h)
            x = self.decoder(h)
            if self.residual:  # the refined point, not the correction, is fed back
                x = point + x
            steps.append(x)
        return torch.stack(steps, dim=1)

    def score(
        self,
        trajs: torch.Tensor,
        cost_volume: torch.Tensor,
        semantic_pred: torch.Tensor,
        hd_map: torch.Tensor,
        commands: list[str] | tuple[str, ...],
        target_points: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, list[CandidateSet]]:
        """Official cost of the commanded candidates, tiled: cost_fc (B, N), cost_fo (B, N, T)."""
        lane, drivable = split_hd_map(hd_map)
        fcs, fos, cands = [], [], []
        for b, command in enumerate(commands):
            cand = self._candidates(command, trajs.shape[1])
            sl = slice(b, b + 1)
            fc, fo = self.cost_function(
                cost_volume[sl],
                trajs[sl, cand.start : cand.start + cand.count, :, :2],
                semantic_pred[sl],
                lane[sl],
                drivable[sl],
                target_points[sl],
            )
            fcs.append(fc.repeat(1, cand.repeats))
            fos.append(fo.repeat(1, cand.repeats, 1))
            cands.append(cand)
        return torch.cat(fcs), torch.cat(fos), cands

    def prior_cost(
        self, trajs: torch.Tensor, cands: list[CandidateSet], egomotion: torch.Tensor | None
    ) -> torch.Tensor | None:
        """The ego-motion prior of the commanded candidates, tiled as the cost: (B, N) or None."""
        if self.ego_prior is None:
            return None
        if egomotion is None:
            raise DataError(
                "this planning head has an ego-motion prior (planning.ego_prior_weight > 0) and "
                "needs egomotion=future_egomotion[:, :receptive_field]"
            )
        rows = []
        for b, cand in enumerate(cands):
            block = trajs[b : b + 1, cand.start : cand.start + cand.count, :, :2]
            rows.append(self.ego_prior(block, egomotion[b : b + 1]).repeat(1, cand.repeats))
        return torch.cat(rows)

    def _plan(
        self,
        cam_front: torch.Tensor,
        trajs: torch.Tensor,
        cost_volume: torch.Tensor,
        semantic_pred: torch.Tensor,
        hd_map: torch.Tensor,
        commands: list[str] | tuple[str, ...],
        target_points: torch.Tensor,
        egomotion: torch.Tensor | None,
    ) -> tuple[PlanResult, list[CandidateSet]]:
        if len(commands) != trajs.shape[0]:
            raise DataError(f"planning got {len(commands)} commands for a batch of {len(trajs)}")
        cost_fc, cost_fo, cands = self.score(
            trajs, cost_volume, semantic_pred, hd_map, commands, target_points
        )
        total = cost_fc + cost_fo.sum(dim=-1)
        prior = self.prior_cost(trajs, cands, egomotion)
        if prior is not None:
            total = total + prior
        best = torch.topk(total, 1, dim=-1, largest=False).indices[:, 0]
        index = torch.stack([c.start + best[b] % c.count for b, c in enumerate(cands)])
        selected = trajs[torch.arange(len(trajs), device=trajs.device), index]
        h0 = self.initial_state(cam_front)
        final = self.refine(selected, h0, target_points)
        return PlanResult(cost_fc, cost_fo, index, selected, h0, final, prior), cands

    def plan(
        self,
        cam_front: torch.Tensor,
        trajs: torch.Tensor,
        cost_volume: torch.Tensor,
        semantic_pred: torch.Tensor,
        hd_map: torch.Tensor,
        commands: list[str] | tuple[str, ...],
        target_points: torch.Tensor,
        egomotion: torch.Tensor | None = None,
    ) -> PlanResult:
        """Score, select (top-1 argmin of C_fc + sum_t C_fo [+ prior]) and refine (module doc)."""
        res, _ = self._plan(
            cam_front, trajs, cost_volume, semantic_pred, hd_map, commands, target_points, egomotion
        )
        return res

    def forward(
        self,
        cam_front: torch.Tensor,
        trajs: torch.Tensor,
        gt_trajs: torch.Tensor,
        cost_volume: torch.Tensor,
        semantic_pred: torch.Tensor,
        hd_map: torch.Tensor,
        commands: list[str] | tuple[str, ...],
        target_points: torch.Tensor,
        egomotion: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor | int, torch.Tensor]:
        """Official call: (loss, final_traj); the loss is the integer 0 in eval mode.

        ``egomotion`` (B, S, 6), the past ego motion, is needed only with an ego-motion prior.
        """
        res, cands = self._plan(
            cam_front, trajs, cost_volume, semantic_pred, hd_map, commands, target_points, egomotion
        )
        if not self.training:
            return 0, res.final_traj
        inputs = (cost_volume, semantic_pred, hd_map, target_points)
        margin = self.margin_loss(res, cands, trajs, gt_trajs, inputs)
        weight = torch.tensor([10.0, 1.0], device=margin.device)
        imitation = F.smooth_l1_loss(res.final_traj[:, :, :2], gt_trajs[:, :, :2], reduction="none")
        return margin * 0.5 + (imitation * weight).mean(), res.final_traj

    def margin_loss(
        self,
        res: PlanResult,
        cands: list[CandidateSet],
        trajs: torch.Tensor,
        gt_trajs: torch.Tensor,
        inputs: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor],
    ) -> torch.Tensor:
        """mean_B max_N relu(sum_t relu(gt_fo - fo) + (gt_fc - fc) + mean_t |tau - tau_gt|^2).

        ``inputs`` = (cost_volume, semantic_pred, hd_map, target_points) as given to plan().
        """
        cost_volume, semantic_pred, hd_map, target_points = inputs
        lane, drivable = split_hd_map(hd_map)
        gt = gt_trajs[:, None] if gt_trajs.ndim == 3 else gt_trajs
        per_sample = []
        for b, cand in enumerate(cands):
            sl = slice(b, b + 1)
            gt_fc, gt_fo = self.cost_function(
                cost_volume[sl],
                gt[sl, :, :, :2],
                semantic_pred[sl],
                lane[sl],
                drivable[sl],
                target_points[sl],
            )
            tiled = trajs[sl, cand.start : cand.start + cand.count].repeat(1, cand.repeats, 1, 1)
            l2 = ((tiled[:, :, :, :2] - gt[sl, :, :, :2]) ** 2).sum(dim=-1)
            excess = F.relu(gt_fo - res.cost_fo[sl]).sum(-1) + (gt_fc - res.cost_fc[sl])
            per_sample.append(F.relu(excess + l2.mean(dim=-1)).max(dim=-1).values)
        return torch.mean(torch.cat(per_sample))
