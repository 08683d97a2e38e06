"""Handlers of shape, indexing, joining and resampling calls (views move time for free).

``x.unsqueeze(d)`` of an untimed tensor is a one-step time axis at d, and ``expand`` growing it
is ``RepeatT``; ``torch.stack`` of one-step tensors is ``ConcatT``; ``torch.cat`` along the time
dim is ``ConcatT`` (after ``TimeFromAxis`` of untimed operands); ``x[:, t]`` on the time dim is
``SliceT``. Views, flattens and transposes that keep time intact emit no node.
"""

from __future__ import annotations

import operator
from collections.abc import Callable
from typing import Any

import torch
import torch.nn.functional as F

from sad_deploy.ir import Cast, Concat, ConcatT, Expand, Pad, RepeatT, Reshape, Upsample
from sad_deploy.tracing.lowering import Call, Lowering
from sad_deploy.tracing.values import UNTIMED, Layout, Value, ir_axis, resolve_shape

Handler = Callable[[Lowering, Call], Any]


def _value(call: Call, obj: Any) -> Value:
    if not isinstance(obj, Value):
        raise call.unsupported(f"expected a traced tensor, got {type(obj).__name__}", "pass one")
    return obj


def _sizes(args: tuple[Any, ...]) -> tuple[int, ...]:
    """Shape arguments given as varargs or as one tuple / torch.Size."""
    if len(args) == 1 and isinstance(args[0], tuple | list | torch.Size):
        return tuple(int(s) for s in args[0])
    return tuple(int(s) for s in args)


def _view(lw: Lowering, call: Call) -> Value:
    x = _value(call, call.args[0])
    sizes = _sizes(call.args[1:] or (call.kwargs["shape"],))
    return lw.reshape(x, resolve_shape(sizes, x.meta.numel * x.meta.steps))


def _flatten(lw: Lowering, call: Call) -> Value:
    x = _value(call, call.args[0])
    shape = x.torch_shape
    start = int(call.arg(1, "start_dim", 0)) % len(shape)
    end = int(call.arg(2, "end_dim", -1)) % len(shape)
    merged = 1
    for s in shape[start : end + 1]:
        merged *= s
    return lw.reshape(x, (*shape[:start], merged, *shape[end + 1 :]))


def _squeeze(lw: Lowering, call: Call) -> Value:
    x = _value(call, call.args[0])
    shape, dim = x.torch_shape, call.arg(1, "dim")
    if dim is None:
        return lw.reshape(x, tuple(s for s in shape if s != 1))
    d = int(dim) % len(shape)
    return x if shape[d] != 1 else lw.reshape(x, shape[:d] + shape[d + 1 :])


def _unsqueeze(lw: Lowering, call: Call) -> Value:
    """An untimed tensor gains a one-step time axis (so expand can repeat it over T)."""
    x = _value(call, call.args[0])
    shape = x.torch_shape
    d = int(call.arg(1, "dim")) % (len(shape) + 1)
    if x.layout.time is None:
        return x.relayout(Layout(d, 0))
    return lw.reshape(x, (*shape[:d], 1, *shape[d:]))


def _expand(lw: Lowering, call: Call) -> Value:
    x = _value(call, call.args[0])
    shape = x.torch_shape
    sizes = tuple(s if t == -1 else t for s, t in zip(shape, _sizes(call.args[1:]), strict=True))
    lay = x.layout
    if lay.time is not None and lay.fold == 0 and x.meta.steps == 1 and sizes[lay.time] != 1:
        x = lw.emit(RepeatT(steps=sizes[lay.time]), [x], layout=lay)
    if sizes == x.torch_shape:
        return x
    if lay.time is not None and lay.fold == 0:
        ir_sizes = sizes[: lay.time] + sizes[lay.time + 1 :]
        return lw.emit(Expand(shape=ir_sizes), [x], layout=lay)
    return lw.emit(Expand(shape=sizes), [lw.untimed(x)])


def _permute(lw: Lowering, call: Call) -> Value:
    x = _value(call, call.args[0])
    return lw.permute(x, _sizes(call.args[1:] or (call.kwargs["dims"],)))


def _transpose(lw: Lowering, call: Call) -> Value:
    x = _value(call, call.args[0])
    rank = len(x.torch_shape)
    a, b = int(call.arg(1, "dim0")) % rank, int(call.arg(2, "dim1")) % rank
    dims = list(range(rank))
    dims[a], dims[b] = dims[b], dims[a]
    return lw.permute(x, tuple(dims))


def _identity(lw: Lowering, call: Call) -> Value:
    return _value(call, call.args[0])


def _to(lw: Lowering, call: Call) -> Value:
    """``.to(dtype)`` / ``.float()``: a Cast when the dtype changes, else nothing."""
    x = _value(call, call.args[0])
    wanted = call.kwargs.get("dtype")
    for a in call.args[1:]:
        wanted = a if isinstance(a, torch.dtype) else wanted
    if call.target == "float":
        wanted = torch.float32
    name = None if wanted is None else str(wanted).removeprefix("torch.")
    if name is None or name == x.meta.dtype:
        return x
    return lw.emit(Cast(dtype=name), [x], layout=x.layout)


def _getitem(lw: Lowering, call: Call) -> Any:
    obj, index = call.args[0], call.args[1]
    if not isinstance(obj, Value):
        return obj[index]
    items = index if isinstance(index, tuple) else (index,)
    explicit = sum(1 for it in items if it is not None and it is not Ellipsis)
    full: list[Any] = []
    for it in items:
        full += [slice(None)] * (len(obj.torch_shape) - explicit) if it is Ellipsis else [it]
    x, d = obj, 0
    for it in full:
        if it is None:
            shape = x.torch_shape
            x, d = lw.reshape(x, (*shape[:d], 1, *shape[d:])), d + 1
        elif isinstance(it, int):
            x = lw.select(x, d, it)
        elif isinstance(it, slice):
            x, d = lw.slice(x, d, it), d + 1
        else:
            raise call.unsupported(f"index of type {type(it).__name__}", "use ints and slices")
    return x


def _cat(lw: Lowering, call: Call) -> Value:
    values = [_value(call, v) for v in call.arg(0, "tensors")]
    if len(values) == 1:
        return values[0]
    d = int(call.arg(1, "dim", 0)) % len(values[0].torch_shape)
    timed = [v for v in values if v.layout.time is not None and v.meta.steps > 1]
    if timed and all(v.layout == Layout(d, 0) for v in timed):
        parts = [lw.to_layout(v, Layout(d, 0), v.torch_shape[d]) for v in values]
        return lw.emit(ConcatT(), parts, layout=Layout(d, 0))
    axis = ir_axis(timed[0].layout, d) if timed else None
    if timed and axis is not None:
        lay, steps = timed[0].layout, timed[0].meta.steps
        parts = [lw.to_layout(v, lay, steps) for v in values]
        return lw.emit(Concat(axis=axis), parts, layout=lay)
    return lw.emit(Concat(axis=d), [lw.untimed(v) for v in values])


def _stack(lw: Lowering, call: Call) -> Value:
    """Stacking one-step tensors makes a time axis (ConcatT); timed ones are concatenated."""
    values = [_value(call, v) for v in call.arg(0, "tensors")]
    d = int(call.arg(1, "dim", 0)) % (len(values[0].torch_shape) + 1)
    parts = [lw.untimed(v) for v in values]
    if all(v.meta.steps == 1 for v in values):
        return lw.emit(ConcatT(), parts, layout=Layout(d, 0))
    shape = parts[0].meta.shape
    grown = [lw.emit(Reshape(shape=(*shape[:d], 1, *shape[d:])), [p]) for p in parts]
    return lw.emit(Concat(axis=d), grown)


def _split(lw: Lowering, call: Call) -> tuple[Value, ...]:
    x = _value(call, call.args[0])
    size, dim = call.arg(1, "split_size_or_sections"), int(call.arg(2, "dim", 0))
    d = dim % len(x.torch_shape)
    total = x.torch_shape[d]
    sizes = [size] * (-(-total // size)) if isinstance(size, int) else list(size)
    out, start = [], 0
    for s in sizes:
        stop = min(start + s, total)
        out.append(lw.slice(x, d, slice(start, stop)))
        start = stop
    return tuple(out)


def _interpolate(lw: Lowering, call: Call) -> Value:
    x = lw.batchlike(_value(call, call.args[0]))
    size, scale = call.arg(1, "size"), call.arg(2, "scale_factor")
    mode, corners = call.arg(3, "mode", "nearest"), call.arg(4, "align_corners")
    if call.arg(5, "recompute_scale_factor") or call.arg(6, "antialias", False):
        raise call.unsupported("recompute_scale_factor / antialias", "leave them unset")

    def pair(v: Any) -> tuple[Any, ...]:
        return tuple(v) if isinstance(v, tuple | list | torch.Size) else (v, v)

    op = Upsample(
        mode=mode,
        size=None if size is None else tuple(int(s) for s in pair(size)),  # type: ignore[arg-type]
        scale=None if scale is None else tuple(float(s) for s in pair(scale)),  # type: ignore[arg-type]
        align_corners=bool(corners),
    )
    return lw.emit(op, [x], layout=x.layout)


def _pad(lw: Lowering, call: Call) -> Value:
    """Constant ``F.pad``; an all-zero padding (SpikingBottleneck on even sizes) is free."""
    x, pad = _value(call, call.args[0]), tuple(call.arg(1, "pad"))
    if call.arg(2, "mode", "constant") != "constant":
        raise call.unsupported("non-constant padding", "use mode='constant'")
    value = float(call.arg(3, "value", 0.0) or 0.0)
    if not any(pad):
        return x
    shape = x.torch_shape
    widths = [(0, 0)] * len(shape)
    for i in range(len(pad) // 2):
        widths[len(shape) - 1 - i] = (int(pad[2 * i]), int(pad[2 * i + 1]))
    lay = x.layout
    padded = [d for d, w in enumerate(widths) if w != (0, 0)]
    if any(ir_axis(lay, d) is None for d in padded):
        x, lay = lw.untimed(x), UNTIMED
    ir_widths = [w for d, w in enumerate(widths) if ir_axis(lay, d) is not None]
    return lw.emit(Pad(widths=tuple(ir_widths), value=value), [x], layout=lay)


FUNCTIONS: dict[Any, Handler] = {
    operator.getitem: _getitem,
    torch.cat: _cat,
    torch.stack: _stack,
    torch.split: _split,
    torch.flatten: _flatten,
    F.interpolate: _interpolate,
    F.pad: _pad,
}

METHODS: dict[str, Handler] = {
    "view": _view,
    "reshape": _view,
    "flatten": _flatten,
    "squeeze": _squeeze,
    "unsqueeze": _unsqueeze,
    "expand": _expand,
    "permute": _permute,
    "transpose": _transpose,
    "contiguous": _identity,
    "clone": _identity,
    "detach": _identity,
    "split": _split,
    "to": _to,
    "float": _to,
}
