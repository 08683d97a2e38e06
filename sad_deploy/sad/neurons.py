"""Spiking neurons of SAD: multi-step and single-step LIF, and the stateless Heaviside unit.

Forward dynamics (what every executor must reproduce), per time step t, membrane V_0 = 0:

    H_t = V_{t-1} + (X_t - V_{t-1}) / tau        (charge; decay_input, v_reset = 0)
    S_t = 1[H_t - v_th >= 0]                      (fire)
    V_t = H_t * (1 - S_t)                         (hard reset to 0)

The charge is written in exactly that operand order because SAD's spikes are chaotic in float32:
the algebraically equal ``0.5 * V + 0.5 * X`` flips spikes downstream. Surrogate gradients only
shape the backward pass: sigmoid(alpha * x) or the arctan surrogate, as the official code picks
per layer.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Literal

import torch
from torch import nn

Surrogate = Literal["sigmoid", "atan"]


def _sigmoid_grad(x: torch.Tensor, alpha: float) -> torch.Tensor:
    s = torch.sigmoid(alpha * x)
    return (1.0 - s) * s * alpha


def _atan_grad(x: torch.Tensor, alpha: float) -> torch.Tensor:
    return alpha / 2.0 / (1.0 + (math.pi / 2.0 * alpha * x).square())


# name -> (d/dx of the smooth stand-in for the step, its alpha): spikingjelly's defaults.
_SURROGATES = {"sigmoid": (_sigmoid_grad, 4.0), "atan": (_atan_grad, 2.0)}


class _Spike(torch.autograd.Function):
    """Heaviside forward; the named surrogate's derivative backward."""

    @staticmethod
    def forward(
        ctx: torch.autograd.function.FunctionCtx, x: torch.Tensor, surrogate: str
    ) -> torch.Tensor:
        ctx.save_for_backward(x)
        ctx.surrogate = surrogate  # type: ignore[attr-defined]
        return (x >= 0).to(x.dtype)

    @staticmethod
    def backward(
        ctx: torch.autograd.function.FunctionCtx, grad: torch.Tensor
    ) -> tuple[torch.Tensor, None]:
        (x,) = ctx.saved_tensors  # type: ignore[attr-defined]
        derivative, alpha = _SURROGATES[ctx.surrogate]  # type: ignore[attr-defined]
        return derivative(x, alpha) * grad, None


# Observers of every value that is thresholded while autograd records (x = input - threshold).
# Training's spike-margin regulariser registers here; inference never pays for it.
SPIKE_OBSERVERS: list[Callable[[torch.Tensor], None]] = []


def spike_fn(x: torch.Tensor, surrogate: Surrogate) -> torch.Tensor:
    """Heaviside step 1[x >= 0] with the named surrogate gradient."""
    if x.requires_grad:
        for observe in SPIKE_OBSERVERS:
            observe(x)
    out: torch.Tensor = _Spike.apply(x, surrogate)
    return out


class Heaviside(nn.Module):
    """Stateless threshold unit S = 1[x >= 0] (SpikingBottleneck and GRU gates)."""

    def __init__(self, surrogate: Surrogate = "atan") -> None:
        super().__init__()
        self.surrogate: Surrogate = surrogate

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return spike_fn(x, self.surrogate)


class LIF(nn.Module):
    """Single-step LIF neuron with explicit membrane state ``v`` (None = 0).

    ``detach_reset`` cuts the reset's gradient path, as spikingjelly does.
    """

    def __init__(
        self,
        tau: float = 2.0,
        v_threshold: float = 1.0,
        surrogate: Surrogate = "atan",
        detach_reset: bool = False,
    ) -> None:
        super().__init__()
        self.tau = tau
        self.v_threshold = v_threshold
        self.surrogate: Surrogate = surrogate
        self.detach_reset = detach_reset
        self.v: torch.Tensor | None = None

    def reset(self) -> None:
        """Clear the membrane (V = 0)."""
        self.v = None

    def step(self, x: torch.Tensor, v: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """One step from state ``v``; returns (spikes, new membrane)."""
        tracked = x.requires_grad or (v is not None and v.requires_grad)
        if not (torch.is_grad_enabled() and tracked):
            return self._step_inference(x, v)
        h = x / self.tau if v is None else v + (x - v) / self.tau
        s = spike_fn(h - self.v_threshold, self.surrogate)
        s_reset = s.detach() if self.detach_reset else s
        return s, h * (1.0 - s_reset)

    def _step_inference(
        self, x: torch.Tensor, v: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The same float32 values as :meth:`step` with fewer passes over memory.

        In place where no autograd graph is recorded. ``h - v_th >= 0`` equals ``h >= v_th`` for
        finite floats (a difference of floats is zero only when they are equal), and
        ``h * 1[not fired]`` is ``h * (1 - s)`` for every h.
        """
        h = x / self.tau if v is None else torch.sub(x, v).div_(self.tau).add_(v)
        fired = h >= self.v_threshold
        return fired.to(x.dtype), h.mul_(fired.logical_not())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s, self.v = self.step(x, self.v)
        return s


class MultiStepLIF(LIF):
    """LIF over a leading time axis: input (T, ...) -> spikes (T, ...).

    The state carries over between calls until ``reset()``; the decoder's ``up1_lif`` relies on
    that (it is called twice per forward). ``inplace`` lets inference overwrite the input with
    the spikes step by step; only modules whose LIF input is a temporary set it.
    """

    def __init__(
        self,
        tau: float = 2.0,
        v_threshold: float = 1.0,
        surrogate: Surrogate = "sigmoid",
        detach_reset: bool = True,
        inplace: bool = False,
    ) -> None:
        super().__init__(tau, v_threshold, surrogate, detach_reset)
        self.inplace = inplace

    def forward(self, x_seq: torch.Tensor) -> torch.Tensor:
        v = self.v
        tracked = x_seq.requires_grad or (v is not None and v.requires_grad)
        recording = torch.is_grad_enabled() and tracked
        out = x_seq if self.inplace and not recording else torch.empty_like(x_seq)
        if not recording:
            self.v = self._run_inference(x_seq, out, v)
            return out
        for t in range(x_seq.shape[0]):  # no list of T tensors plus a stack
            out[t], v = self.step(x_seq[t], v)
        self.v = v
        return out

    def _run_inference(
        self, x_seq: torch.Tensor, out: torch.Tensor, v: torch.Tensor | None
    ) -> torch.Tensor:
        """All steps into ``out`` (may be ``x_seq``) without autograd; returns V_T.

        The values of :meth:`_step_inference` step by step, with no full-size temporary and
        no bool mask (comparisons that write floats are the fast ones): X_t - V lands in
        ``out[t]`` (X_t is not read again), the charge accumulates in the membrane buffer
        (``addcdiv`` with value 1 is V + (X_t - V) / tau, the same rounding), the spikes
        overwrite ``out[t]`` and the reset multiplies by 1[H < v_th] = 1 - S (NaN included).
        """
        tau = torch.tensor(self.tau, dtype=x_seq.dtype)
        v = None if v is None else v.clone()  # a stored state may still be read elsewhere
        keep = torch.empty(x_seq.shape[1:], dtype=x_seq.dtype)
        for t in range(x_seq.shape[0]):
            if v is None:
                v = torch.div(x_seq[t], self.tau)
            else:
                v.addcdiv_(torch.sub(x_seq[t], v, out=out[t]), tau)
            torch.ge(v, self.v_threshold, out=out[t])
            v.mul_(torch.lt(v, self.v_threshold, out=keep))
        assert v is not None  # T >= 1
        return v


def reset_neurons(module: nn.Module) -> None:
    """Reset the membrane of every LIF inside ``module``."""
    for m in module.modules():
        if isinstance(m, LIF):
            m.reset()
