"""Explicit neuron state: LIF membranes are values passed in and returned, never hidden.

LIF, per step t (``sad_deploy.kernels.neuron.lif_step``, bitwise the torch model's):

    H_t = V_{t-1} + (X_t - (V_{t-1} - v_reset)) / tau        (decay_input)
    S_t = 1[H_t - v_threshold >= 0]
    V_t = H_t * (1 - S_t) + v_reset * S_t                     (hard reset)

A ``NeuronState`` maps an LIF node name to its membrane (per-step shape). ``run`` takes an
optional initial state (V_0 of LIFs that have no ``v0`` input) and returns V_T of every LIF.
``LIFMembrane`` nodes read the membrane of the LIF with the same fields and inputs, so an LIF
and its read-out are computed once.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TypeAlias

import torch

from sad_deploy.errors import ExecutionError
from sad_deploy.ir import LIF, LIFMembrane, Node
from sad_deploy.kernels import lif_step

NeuronState: TypeAlias = Mapping[str, torch.Tensor]
"""LIF node name -> membrane potential V (the node's per-step shape)."""

NeuronKey: TypeAlias = tuple[object, ...]


def neuron_key(node: Node) -> NeuronKey:
    """Identity of the neurons an LIF or LIFMembrane node runs: fields and inputs."""
    op = node.op
    assert isinstance(op, LIF | LIFMembrane)
    return (op.tau, op.v_threshold, op.v_reset, op.decay_input, node.inputs)


def _is_sad_lif(op: LIF | LIFMembrane) -> bool:
    return op.decay_input and op.v_reset == 0.0


def lif_advance(
    op: LIF | LIFMembrane, x_t: torch.Tensor, v: torch.Tensor | None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One step: (spikes S_t, membrane V_t, fired mask) from X_t and V_{t-1} (None: reset).

    SAD's LIF (decay_input, v_reset 0) takes fewer passes over memory, bitwise the same:
    (X - V) / tau + V == V + (X - V) / tau, ``H >= v_th`` == ``H - v_th >= 0`` for finite
    floats, and H * 1[not fired] == H * (1 - S). ``v`` may be overwritten.
    """
    if _is_sad_lif(op):
        h = x_t / op.tau if v is None else torch.sub(x_t, v).div_(op.tau).add_(v)
        fired = h >= op.v_threshold
        return fired.to(x_t.dtype), h.mul_(fired.logical_not()), fired
    s, v_new = lif_step(op, x_t, v)
    return s, v_new, s != 0


def fires_only_where_driven(op: LIF | LIFMembrane, v0: torch.Tensor | None) -> bool:
    """Whether an LIF provably never fires at a step whose input X_t is 0 (so the neurons that
    fire are a subset of those with non-zero input, and counting them needs no extra mask).

    SAD's LIF with tau >= 1 and v_threshold > 0: V stays below the threshold (0 after a spike,
    H < v_th otherwise; NaN compares false throughout), and with X_t = 0,
    H = V + (0 - V) / tau lies between 0 and V in float arithmetic, hence below the threshold.
    So this holds when V_0 (None: 0) is below the threshold too.
    """
    if not (_is_sad_lif(op) and op.tau >= 1.0 and op.v_threshold > 0.0):
        return False
    return v0 is None or not bool((v0 >= op.v_threshold).any())


def lif_step_into(
    op: LIF | LIFMembrane, x_t: torch.Tensor, v: torch.Tensor | None, out_t: torch.Tensor,
    scratch: torch.Tensor,
) -> torch.Tensor:  # fmt: skip
    """One step writing S_t into ``out_t`` (may be ``x_t``); returns V_t (``v`` overwritten).

    For SAD's LIF the values of ``lif_advance`` with no full-size temporary and no bool mask
    (comparisons that write floats are the fast ones): X_t - V lands in ``out_t`` (X_t is not
    read again), the charge accumulates in the membrane (``addcdiv`` with value 1 is
    V + (X_t - V) / tau, the same rounding), S_t = 1[H >= v_th] overwrites ``out_t`` and the
    reset multiplies by 1[H < v_th] from ``scratch`` (a float buffer of the step's shape),
    which is 1 - S_t for every H, NaN included.
    """
    if not _is_sad_lif(op):
        s, v_new, _ = lif_advance(op, x_t, v)
        out_t.copy_(s)
        return v_new
    if v is None:
        v = torch.div(x_t, op.tau)
    else:
        v.addcdiv_(torch.sub(x_t, v, out=out_t), torch.tensor(op.tau, dtype=v.dtype))
    torch.ge(v, op.v_threshold, out=out_t)
    torch.lt(v, op.v_threshold, out=scratch)
    return v.mul_(scratch)


def run_lif(
    op: LIF | LIFMembrane, x: torch.Tensor, v0: torch.Tensor | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """All steps of x (T, *shape) from V_0 = v0: (spikes (T, *shape), V_T)."""
    spikes = torch.empty_like(x)
    v = None if v0 is None else v0.clone()
    for t in range(x.shape[0]):
        spikes[t], v, _ = lif_advance(op, x[t], v)
    assert v is not None  # T >= 1 by the IR's invariants
    return spikes, v


def initial_membrane(
    node: Node, ins: tuple[torch.Tensor, ...], state: NeuronState
) -> torch.Tensor | None:
    """V_0 of an LIF node: its ``v0`` input, else the given state, else None (reset)."""
    if len(ins) == 2:
        return ins[1][0]
    v = state.get(node.name)
    if v is None:
        return None
    want = tuple(ins[0].shape[1:])
    if tuple(v.shape) != want or v.dtype != ins[0].dtype:
        raise ExecutionError(
            f"{node.where()}: initial state has shape {list(v.shape)} {v.dtype}, expected "
            f"{list(want)} {ins[0].dtype}; pass the membrane a previous run returned"
        )
    return v
