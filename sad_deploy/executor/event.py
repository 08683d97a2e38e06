"""Event-driven synapse kernels: each spike is an event that touches only the synapses it reaches.

For a conv with spike input at one step, the active input positions (n, c, h, w) are gathered
once; for every kernel tap (u, v) the events whose output position

    i = (h + pad_h - u * dil_h) / stride_h,   j = (w + pad_w - v * dil_w) / stride_w

is integral and inside the output receive the weight slice w[group(c), c mod C_g, u, v] by a
scatter-add (``index_put_`` with accumulation), so padded borders, strides, dilation and groups
are exact by construction. The synaptic event count (ACs) is the number of delivered
(event, tap, non-zero weight) triples. A linear layer scatters weight column f for each
active feature f.

Float guarantee: each output sums the same weights (plus bias) in float32 as torch's dense
conv, but in event order, so real outputs may differ from the dense backend in the last bits
(on the tiny SAD model: <= 5e-7 relative, no spike flipped in our runs; a flip near threshold
is possible and then counts downstream differ). When every partial sum is exactly
representable (integer or dyadic weights) outputs and counts are bitwise equal to the dense
backend's. A quantized program's core nodes run in integers; its float nodes (for example a
real residual stream the quantizer keeps in float) take the dense kernel in both backends
(``Context.float_reference``), so both equal ``run_quantized`` bit for bit.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import torch

from sad_deploy.ir import Conv2d, Linear


@dataclass(frozen=True, slots=True)
class EventResult:
    """Every step of an event-driven synapse op (steps stacked along the batch axis)."""

    out: torch.Tensor
    events: list[int]
    """Synaptic events of each step: (spike, reached synapse with a non-zero weight) pairs."""
    per_output: torch.Tensor | None
    """Events reaching each output element (float64, output shape), when asked for; with
    input-channel parts, (T, parts, ...): the events of each part's channels."""


Parts = tuple[torch.Tensor, int] | None
"""The input-channel part of every input channel (a linear's features) and the number of
parts, for per-part event counts; None: unsplit."""


def _tap_rows(
    size_in: int, size_out: int, k: int, pad: int, stride: int, dil: int, scale: int
) -> torch.Tensor:
    """R[u, p] = scale * (output index reached from input p by tap u), or -2**62 if none.

    o = (p + pad - u * dil) / stride must be integral and in [0, size_out).
    """
    p = torch.arange(size_in)
    rows = torch.full((k, size_in), -(2**62), dtype=torch.int64)
    for u in range(k):
        num = p + pad - u * dil
        o = torch.div(num, stride, rounding_mode="floor")
        ok = (num >= 0) & (num - o * stride == 0) & (o < size_out)
        rows[u, ok] = o[ok] * scale
    return rows


def _tap_weights(weight: torch.Tensor, groups: int) -> torch.Tensor:
    """wt[u, v, c] = the (O_g,) weight slice an event of input channel c uses at tap (u, v)."""
    o_ch, c_g, kh, kw = weight.shape
    w = weight.reshape(groups, o_ch // groups, c_g, kh, kw)  # channel c = g * C_g + c_local
    return w.permute(3, 4, 0, 2, 1).reshape(kh, kw, groups * c_g, o_ch // groups).contiguous()


def conv2d_events(
    op: Conv2d,
    weight: torch.Tensor,
    bias: torch.Tensor | None,
    x: torch.Tensor,
    want_per_output: bool = False,
    steps: int = 1,
    parts: Parts = None,
) -> EventResult:
    """A conv on spikes x (steps * N, C, H, W), every step at once: weight slices per event.

    Events of all steps are scattered together (the steps are independent images of one
    batch); the events each spike delivers are summed per step from its own taps. With
    ``parts`` the per-output events are kept per input-channel part (``EventResult``).
    """
    n_b, _, h_in, w_in = x.shape
    o_ch, c_g, kh, kw = weight.shape
    groups = op.groups
    ho = (h_in + 2 * op.padding[0] - op.dilation[0] * (kh - 1) - 1) // op.stride[0] + 1
    wo = (w_in + 2 * op.padding[1] - op.dilation[1] * (kw - 1) - 1) // op.stride[1] + 1
    wt = _tap_weights(weight, groups)
    nnz = (wt != 0).sum(dim=-1)
    mask = (wt != 0).to(torch.float64) if want_per_output else None
    rows_out = n_b * ho * wo * groups
    # One spare row takes the events a tap does not deliver (outside the output or between
    # strides), so every tap scatters the whole event list without compaction.
    acc = torch.zeros(rows_out + 1, o_ch // groups, dtype=x.dtype)
    n_parts = 1 if parts is None else parts[1]
    per = None
    if want_per_output:  # (row, out channel in the group), or (row, part, ...) when split
        per = torch.zeros(rows_out + 1, *((n_parts,) if parts is not None else ()), o_ch // groups,
                          dtype=torch.float64)  # fmt: skip
    n, c, h, w = x.nonzero().unbind(1)
    part = () if parts is None else (parts[0].index_select(0, c),)
    base = n * (ho * wo * groups) + torch.div(c, c_g, rounding_mode="floor")
    rh = _tap_rows(h_in, ho, kh, op.padding[0], op.stride[0], op.dilation[0], wo * groups)
    rw = _tap_rows(w_in, wo, kw, op.padding[1], op.stride[1], op.dilation[1], groups)
    by_w = [rw[v].index_select(0, w) for v in range(kw)]
    reached = torch.zeros(len(c), dtype=torch.int64)
    for u in range(kh):
        at_h = base + rh[u].index_select(0, h)
        for v in range(kw):
            rows = at_h + by_w[v]
            ok = rows >= 0  # an invalid tap on either axis makes the row hugely negative
            rows = torch.where(ok, rows, rows_out)
            acc.index_put_((rows,), wt[u, v].index_select(0, c), accumulate=True)
            reached += nnz[u, v].index_select(0, c) * ok
            if per is not None and mask is not None:
                per.index_put_((rows, *part), mask[u, v].index_select(0, c), accumulate=True)
    out = acc[:rows_out].reshape(n_b, ho, wo, o_ch).permute(0, 3, 1, 2)
    if bias is not None:
        out = out + bias.reshape(1, o_ch, 1, 1)
    per_out = None
    if per is not None and parts is None:
        per_out = per[:rows_out].reshape(n_b, ho, wo, o_ch).permute(0, 3, 1, 2)
    elif per is not None:  # rows (n, h, w, group) x (part, out channel in the group)
        per_out = per[:rows_out].reshape(n_b, ho, wo, groups, n_parts, o_ch // groups)
        per_out = per_out.permute(0, 4, 3, 5, 1, 2).reshape(n_b, n_parts, o_ch, ho, wo)
    step = torch.div(n, n_b // steps, rounding_mode="floor")
    events = torch.zeros(steps, dtype=torch.int64).index_add_(0, step, reached)
    return EventResult(out.contiguous(), events.tolist(), per_out)


def linear_events(
    weight: torch.Tensor,
    bias: torch.Tensor | None,
    x: torch.Tensor,
    want_per_output: bool = False,
    steps: int = 1,
    parts: Parts = None,
) -> EventResult:
    """A linear layer on spikes x (steps, ..., F): scatter weight column f per event."""
    lead, f_in = x.shape[:-1], x.shape[-1]
    o_f = weight.shape[0]
    flat = x.reshape(-1, f_in)
    rows, f = flat.nonzero().unbind(1)
    wt = weight.t().contiguous()
    acc = torch.zeros(flat.shape[0], o_f, dtype=x.dtype)
    acc.index_put_((rows,), wt.index_select(0, f), accumulate=True)
    nnz = (wt != 0).sum(dim=1)
    step = torch.div(rows, flat.shape[0] // steps, rounding_mode="floor")
    events = torch.zeros(steps, dtype=torch.int64).index_add_(0, step, nnz.index_select(0, f))
    per = None
    if want_per_output:
        hits = (wt.index_select(0, f) != 0).to(torch.float64)
        if parts is None:
            per = torch.zeros(flat.shape[0], o_f, dtype=torch.float64)
            per = per.index_put_((rows,), hits, accumulate=True).reshape(*lead, o_f)
        else:
            per = torch.zeros(flat.shape[0], parts[1], o_f, dtype=torch.float64)
            per.index_put_((rows, parts[0].index_select(0, f)), hits, accumulate=True)
            per = _parts_second(per, lead)
    out = acc if bias is None else acc + bias
    return EventResult(out.reshape(*lead, o_f), events.tolist(), per)


def _parts_second(per: torch.Tensor, lead: tuple[int, ...]) -> torch.Tensor:
    """(rows, parts, O) per-output events as (T, parts, ...) with lead = (T, ...)."""
    return torch.movedim(per.reshape(*lead, per.shape[1], per.shape[2]), -2, 1)


_POOL: list[ThreadPoolExecutor] = []


def _pool() -> ThreadPoolExecutor:
    if not _POOL:
        _POOL.append(ThreadPoolExecutor(max_workers=max(torch.get_num_threads(), 1)))
    return _POOL[0]


def _conv_steps(
    op: Conv2d, weight: torch.Tensor, bias: torch.Tensor | None, x: torch.Tensor, per: bool,
    parts: Parts,
) -> EventResult:  # fmt: skip
    res = conv2d_events(op, weight, bias, x.flatten(0, 1), per, x.shape[0], parts)
    per_out = None if res.per_output is None else res.per_output.unflatten(0, x.shape[:2])
    if per_out is not None and parts is not None:
        per_out = per_out.movedim(2, 1)  # (T, N, parts, ...) -> (T, parts, N, ...)
    return EventResult(res.out.unflatten(0, x.shape[:2]), res.events, per_out)


def synapse_events(
    op: Conv2d | Linear,
    weight: torch.Tensor,
    bias: torch.Tensor | None,
    x: torch.Tensor,
    want_per_output: bool = False,
    parts: Parts = None,
) -> EventResult:
    """Every step of an event-driven synapse op on held spikes x (T, ...), out (T, ...).

    A scatter runs on one core, so the steps of a conv are split among torch's threads
    (disjoint outputs; the events of each step are still processed together).
    """
    if isinstance(op, Linear):
        return linear_events(weight, bias, x, want_per_output, x.shape[0], parts)
    workers = min(torch.get_num_threads(), x.shape[0])
    if workers < 2:
        return _conv_steps(op, weight, bias, x, want_per_output, parts)
    # Each worker runs its scatter single-threaded: torch's own intra-op threads on top of
    # the workers would oversubscribe the cores (measured slower than one thread alone).
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        chunks = list(
            _pool().map(
                lambda p: _conv_steps(op, weight, bias, p, want_per_output, parts),
                torch.tensor_split(x, workers),
            )
        )
    finally:
        torch.set_num_threads(threads)
    per = [p.per_output for p in chunks]
    return EventResult(
        torch.cat([p.out for p in chunks]),
        [e for p in chunks for e in p.events],
        None if per[0] is None else torch.cat([q for q in per if q is not None]),
    )
